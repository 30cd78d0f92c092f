"""A pass over a bag's stamps, for ``tagvio inspect``: per topic the time span, rate and disorder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tagvio.io.bag_reader import Stamper
from tagvio.io.bag_topics import open_reader

__all__ = ["TopicStamps", "scan_stamps"]


@dataclass(frozen=True)
class TopicStamps:
    """Stamps of one topic: first/last (ns), count, median period (ns; 0 with < 2 messages), and how
    many stamps go back (``n_backwards``) or repeat (``n_repeats``) relative to the one before.
    ``from_header`` says whether the stamps are header stamps (else receive times)."""

    name: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int
    median_period_ns: int
    n_backwards: int
    n_repeats: int
    from_header: bool

    @property
    def rate_hz(self) -> float:
        return 1e9 / self.median_period_ns if self.median_period_ns > 0 else 0.0


def scan_stamps(path: str | Path, time_source: str = "header") -> list[TopicStamps]:
    """Read every message's stamp (header stamps straight from the serialized bytes, no decoding;
    receive times for types without a leading header or with ``time_source="receive"``)."""
    with open_reader(path) as reader:
        stamper = Stamper(reader.typestore, bool(reader.is2), time_source == "receive")
        stamps: dict[str, list[int]] = {}
        types: dict[str, str] = {}
        for conn, recv_ns, raw in reader.messages():
            stamps.setdefault(conn.topic, []).append(stamper.raw(raw, conn.msgtype, recv_ns))
            types[conn.topic] = conn.msgtype
        out = []
        for name in sorted(stamps):
            t = np.asarray(stamps[name], dtype=np.int64)
            d = np.diff(t)
            pos = d[d > 0]
            out.append(TopicStamps(
                name, types[name], int(t.size), int(t.min()), int(t.max()),
                int(np.median(pos)) if pos.size else 0, int((d < 0).sum()), int((d == 0).sum()),
                not stamper.receive and stamper.has_header(types[name]),
            ))
        return out
