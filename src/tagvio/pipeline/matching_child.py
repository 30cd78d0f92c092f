"""The child side of the matching process (:mod:`tagvio.pipeline.vo_process` is the parent's):
:func:`child_main` waits for its spec, builds the matching side (:class:`Spec` -> :class:`Side`),
measures every frame and sends it, and applies the parent's acknowledgements through the
feedback gate (:class:`_Gate`); the messages' types both sides share (:class:`MatchingFinal`).
:mod:`tagvio.pipeline.child` starts the process and calls :func:`child_main` in it; the protocol
is described in :mod:`tagvio.pipeline.vo_process`.
"""

from __future__ import annotations

import pickle
import signal
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from multiprocessing.reduction import ForkingPickler
from types import MappingProxyType
from typing import Any, Protocol

from tagvio.errors import TagvioError
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map, MapSnapshot
from tagvio.mapping.mappoint import MapPoint
from tagvio.pipeline.map_mirror import DeltaTracker, apply_ops
from tagvio.pipeline.measure import MeasuredFrame
from tagvio.pipeline.vo import VisualMeasurer
from tagvio.threads import limit_blas_threads

__all__ = ["MatchingFinal", "Side", "Spec", "child_main"]


def _mappingproxy(d: dict[Any, Any]) -> Mapping[Any, Any]:
    return MappingProxyType(d)


def _reduce_mappingproxy(m: Mapping[Any, Any]) -> tuple[Any, tuple[dict[Any, Any]]]:
    return _mappingproxy, (dict(m),)


# The messages' read-only mappings (FrontendResult.counts, ...) cross the pipes as what they are.
ForkingPickler.register(MappingProxyType, _reduce_mappingproxy)


@dataclass(frozen=True)
class MatchingFinal:
    """The matching side's state at the end: the map and the frontends' counts."""

    snapshot: MapSnapshot
    summary: dict[str, Any]  # the run summary's ``map`` and ``visual_frontend`` sections
    status_counts: dict[str, int]
    points: tuple[MapPoint, ...] | None = None  # live and retired points (DriveSpec(keep_points=True))


class Side(Protocol):
    """The matching side built in the child: its map, its measurer (whose ``before_measure`` the
    child sets to the feedback gate; None where no visual frontend runs, ``tags`` mode: the
    child then only reads, decodes and detects), the item stream, small per-frame counters, the
    final state."""

    map: Map

    @property
    def measurer(self) -> VisualMeasurer | None: ...

    def items(self) -> Iterator[ImuSample | MeasuredFrame]: ...

    def stats(self) -> dict[str, Any]: ...

    def final(self) -> MatchingFinal: ...


class Spec(Protocol):
    """What the child builds its matching side from (picklable):
    :class:`~tagvio.pipeline.vo_sides.DriveSpec` or :class:`~tagvio.pipeline.vo_sides.RunSpec`."""

    def build(self) -> Side: ...


# ------------------------------------------------------------------------ the child


class _Stop(Exception):
    """The parent said stop, or it is gone."""


class _Interrupt(Exception):
    """The parent stopped the run early and asks for the map (``("interrupt", ops)``)."""

    def __init__(self, ops: Any) -> None:
        super().__init__("interrupt")
        self.ops = ops


class _Link:
    """The child's ends of the two pipes; a closed pipe means the parent is gone."""

    def __init__(self, data: Any, ctl: Any) -> None:
        self.data, self.ctl = data, ctl

    def send(self, msg: tuple[Any, ...]) -> None:
        try:
            self.data.send(msg)
        except (BrokenPipeError, EOFError, ConnectionError) as exc:
            raise _Stop from exc

    def recv(self) -> tuple[Any, ...]:
        try:
            msg: tuple[Any, ...] = self.ctl.recv()
        except (EOFError, ConnectionError) as exc:
            raise _Stop from exc
        if msg[0] == "stop":
            raise _Stop
        if msg[0] == "interrupt":
            raise _Interrupt(msg[1])
        return msg

    def poll(self) -> bool:
        try:
            return bool(self.ctl.poll())
        except (EOFError, ConnectionError) as exc:
            raise _Stop from exc


class _Gate:
    """Before frame j is measured: apply exactly the acknowledgements of frames < j - lag."""

    def __init__(self, link: _Link, lag: int | None, side: Side) -> None:
        self.link, self.lag, self.side = link, lag, side
        self.frames = 0  # frames measured so far
        self.acked = 0  # acknowledgements applied
        self.wait_ms = 0.0

    def wait(self) -> None:
        j, self.frames = self.frames, self.frames + 1
        t0 = time.perf_counter()
        if self.lag is None:
            while self.link.poll():
                self.apply(self.link.recv())
        else:
            while self.acked < j - self.lag:
                self.apply(self.link.recv())
        self.wait_ms += 1e3 * (time.perf_counter() - t0)

    def apply(self, msg: tuple[Any, ...]) -> None:
        if msg[0] != "ack":
            raise TagvioError(f"matching process: unexpected message {msg[0]!r} during the run")
        _, ops, fb = msg
        apply_ops(self.side.map, ops)
        if self.side.measurer is not None:
            self.side.measurer.post_feedback(fb)
        self.acked += 1


def child_main(data: Any, ctl: Any) -> None:
    """The matching process's body (:mod:`tagvio.pipeline.child` starts it): waits for its spec
    ``("spec", spec, lag, max_ahead)``, then measures and sends (module docstring)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle; it stops us
    limit_blas_threads()  # a spawned process starts with the libraries' defaults again
    link = _Link(data, ctl)
    try:
        msg = link.recv()  # the spec comes through the pipe: a dead child makes the send fail
        if msg[0] != "spec":
            raise TagvioError(f"matching process: expected its spec first, got {msg[0]!r}")
        _, spec, lag, max_ahead = msg
        side = spec.build()
        cpu0 = time.process_time()  # the start (interpreter, imports, the side) is not matching
        gate = _Gate(link, lag, side)
        if side.measurer is not None:
            side.measurer.before_measure = gate.wait
        tracker = DeltaTracker(side.map)
        imus: list[ImuSample] = []
        sent = 0
        for item in side.items():
            if isinstance(item, ImuSample):
                imus.append(item)
                continue
            fm = item.measurements
            stats = side.stats()
            stats["gate_wait_ms"] = gate.wait_ms
            stats["cpu_s"] = time.process_time() - cpu0
            link.send(("frame", imus, item, tracker.delta(fm.t_ns, fm.points), stats))
            imus = []
            sent += 1
            # bounded when free-running (no lag, or no visual frontend and so no feedback to wait for)
            while (lag is None or side.measurer is None) and gate.acked < sent - max_ahead:
                gate.apply(link.recv())
        stats = side.stats()
        stats["gate_wait_ms"] = gate.wait_ms
        stats["cpu_s"] = time.process_time() - cpu0  # the child's CPU time since its start-up
        stats["cpu_start_s"] = cpu0
        link.send(("end", imus, stats))
        while True:  # late acknowledgements, then the estimator's last writes and the final map
            msg = link.recv()
            if msg[0] == "ack":
                gate.apply(msg)
            elif msg[0] == "finish":
                apply_ops(side.map, msg[1])
                link.send(("final", side.final()))
                return
    except _Stop:
        return
    except _Interrupt as stop:  # the run stopped early: the estimator's last writes, the map back
        try:
            apply_ops(side.map, stop.ops)
            link.send(("final", side.final()))
        except _Stop:
            pass
    except BaseException as exc:  # to the parent, which raises it
        tb = traceback.format_exc()
        blob: bytes | None
        try:
            blob = pickle.dumps(exc)
            pickle.loads(blob)
        except Exception:
            blob = None
        try:
            link.send(("error", blob, type(exc).__name__, str(exc), tb))
        except _Stop:
            pass
    finally:
        for c in (data, ctl):
            c.close()
