"""Run progress: what the run loop reports after each frame, and a one-line bar for terminals.

The library does not print: :class:`ProgressBar` writes to the stream it is given (the CLI gives
``sys.stderr``) and only when that stream is a terminal, unless told otherwise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TextIO

__all__ = ["ProgressBar", "ProgressInfo"]


@dataclass(frozen=True)
class ProgressInfo:
    """Where a run is: frames done, data time reached (ns), the expected data span (ns, None
    when unknown), states written so far and the estimator's last status."""

    frames: int
    t_ns: int
    start_ns: int | None
    end_ns: int | None
    states: int
    status: str

    @property
    def fraction(self) -> float | None:
        if self.start_ns is None or self.end_ns is None or self.end_ns <= self.start_ns:
            return None
        return min(1.0, max(0.0, (self.t_ns - self.start_ns) / (self.end_ns - self.start_ns)))


class ProgressBar:
    """A single-line progress bar redrawn in place (``\\r``), at most every ``min_interval_s``.

    ``enabled`` None: on when ``stream.isatty()``. Use as a callable ``progress=`` of
    :func:`tagvio.pipeline.runner.run` and call :meth:`close` (or use ``with``) at the end.
    """

    def __init__(self, stream: TextIO, enabled: bool | None = None, width: int = 30,
                 min_interval_s: float = 0.1) -> None:
        self.stream = stream
        self.enabled = bool(stream.isatty()) if enabled is None else enabled
        self.width = width
        self.min_interval_s = min_interval_s
        self._t0: float | None = None
        self._last_draw = -1e9
        self._drawn = False
        self._last_len = 0

    def line(self, info: ProgressInfo, wall_s: float) -> str:
        """The text of the bar for ``info`` after ``wall_s`` seconds."""
        frac = info.fraction
        start = info.start_ns if info.start_ns is not None else info.t_ns
        data_s = max(0.0, (info.t_ns - start) * 1e-9)
        rtf = f"{data_s / wall_s:.1f}x real time" if wall_s > 0 and data_s > 0 else ""
        status = info.status.split(":", 1)[0]
        if frac is not None:
            n = round(frac * self.width)
            bar = "[" + "#" * n + "." * (self.width - n) + f"] {100 * frac:3.0f}%"
            total_s = ((info.end_ns or 0) - start) * 1e-9
            where = f"{data_s:.1f}/{total_s:.1f} s"
        else:
            bar = ""
            where = f"{data_s:.1f} s"
        parts = [p for p in (bar, where, f"{info.frames} frames", f"{info.states} states", rtf, status) if p]
        return "  ".join(parts)

    def __call__(self, info: ProgressInfo) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if self._t0 is None:
            self._t0 = now
        if now - self._last_draw < self.min_interval_s and info.fraction != 1.0:
            return
        self._last_draw = now
        text = self.line(info, now - self._t0)
        pad = " " * max(0, self._last_len - len(text))
        self.stream.write("\r" + text + pad)
        self.stream.flush()
        self._last_len = len(text)
        self._drawn = True

    def close(self) -> None:
        """End the bar's line (only if something was drawn)."""
        if self._drawn:
            self.stream.write("\n")
            self.stream.flush()
            self._drawn = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
