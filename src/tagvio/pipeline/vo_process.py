"""The matching side of visual odometry in a process of its own.

Why: gtsam's Python wrapper holds the GIL in ``optimize()`` and the tag corner factor calls back
into Python, so a matching *thread* and the tracking thread mostly alternate instead of running
in parallel (docs/vo.md, Speed). A child process has its own interpreter: image decoding, tag
detection and the visual frontends run there, on the other core, beside the estimator.

What runs where:

- **child** (``tagvio-matching``): reads the source itself (the run's :class:`RunSetup` or a
  picklable item source), assembles and decodes frames, detects tags, runs the visual frontends
  on its own :class:`~tagvio.mapping.map.Map`, and predicts with its own copy of the IMU stream.
  Per frame it sends one message: the frame's IMU samples, the measured frame, the frame's
  :class:`~tagvio.pipeline.map_mirror.MapDelta` and small counters.
- **parent**: the estimator with a :class:`~tagvio.pipeline.map_mirror.MapMirror` as its map,
  the output files. After each frame it sends one acknowledgement: the estimator's map writes
  (replayed on the real map) and the :class:`~tagvio.pipeline.vo.PoseFeedback`.

Determinism: the child measures frame ``j`` only after it has applied the acknowledgements of
frames ``0 .. j - 1 - lag`` and no later ones, so the feedback a frame sees does not depend on
timing: the results are identical run after run for any ``lag``. ``lag=0`` is the sequential
mode (bit-identical to ``drive(..., threaded=False)``, tested) with no overlap; ``lag=1`` (the
default) lets the child match frame k+1 while the parent tracks frame k: the frontend's
prediction and keyframe poses then come from the refined window one frame older. ``lag=None``:
the child never waits (applies whatever feedback has arrived; timing-dependent like the threaded
mode; it runs ahead by at most ``max_ahead`` frames).

Errors: an exception in the child is sent to the parent and raised there with its type and
message (pickled when it can be), with the child's traceback as a note. The parent stops the child
when it stops early (its own exception, Ctrl-C: the child ignores SIGINT and is told to stop) and
always joins it (:meth:`MatchingProcess.close`; terminated if it does not stop in time), so no
child outlives its run.
"""

from __future__ import annotations

import pickle
import time
from collections.abc import Iterator
from typing import Any

from tagvio.errors import ConfigError, TagvioError
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.io.records import ImuSample
from tagvio.pipeline.child import StartedChild, stop_process
from tagvio.pipeline.map_mirror import MapMirror
from tagvio.pipeline.matching_child import MatchingFinal, Side, Spec
from tagvio.pipeline.measure import MeasuredFrame
from tagvio.pipeline.vo import (
    VO_MODES,
    DrivenFrame,
    PoseFeedback,
    track,
)

__all__ = ["MatchingFinal", "MatchingProcess", "Side", "Spec", "drive_process"]

# ------------------------------------------------------------------------ the parent


def _refreeze(mf: MeasuredFrame) -> MeasuredFrame:
    """Unpickled arrays are writable: make the messages' arrays read-only again."""
    for r in mf.measurements.points.values():
        for name in ("point_ids", "uv", "xn", "has_position", "new_ids"):
            getattr(r, name).setflags(write=False)
    for msg in mf.measurements.tags.values():
        for d in msg.detections:
            d.corners.setflags(write=False)
    return mf


def _child_error(msg: tuple[Any, ...]) -> BaseException:
    """The exception of an ``("error", ...)`` message: the child's own (type and message) when it
    unpickles, else a :class:`TagvioError` with its type name and message; the child's traceback
    as a note."""
    _, blob, name, text, tb = msg
    err: Any = None
    if blob is not None:
        try:
            err = pickle.loads(blob)
        except Exception:
            err = None
    if not isinstance(err, BaseException):
        err = TagvioError(f"{name}: {text}")
    err.add_note(f"raised in the matching process (tagvio-matching):\n{tb}")
    return err


class MatchingProcess:
    """The parent's handle on the matching process (see the module docstring).

    Use as a context manager (or call :meth:`close`): :meth:`items` yields the IMU samples and
    measured frames in order; after each frame :meth:`post_feedback` takes the estimator's
    feedback, sent with the mirror's recorded writes when the next item is asked for;
    :meth:`finish` (after the estimator's own ``finish``) sends the last writes and returns the
    :class:`MatchingFinal`."""

    def __init__(self, spec: Spec, lag: int | None = 1, *, mirror: MapMirror | None = None,
                 start_method: str = "spawn", max_ahead: int = 4, child: StartedChild | None = None) -> None:
        if lag is not None and (not isinstance(lag, int) or lag < 0):
            if child is not None:
                child.close()
            raise ConfigError(f"MatchingProcess: lag must be a frame count >= 0 or None, got {lag!r}")
        self.mirror = mirror if mirror is not None else MapMirror()
        self.lag = lag
        # a child started ahead (it imported while the parent set up), else one started now
        started = child if child is not None else StartedChild(start_method)
        self._proc, self._data, self._ctl = started.take()
        self._closed = False
        self._fb: PoseFeedback | None = None
        self.stats: dict[str, Any] = {}
        self.wait_ms = 0.0  # time the parent waited for the child's messages
        self.frames = 0
        self._ended = False
        self._final: MatchingFinal | None = None
        try:
            self._send(("spec", spec, lag, max_ahead))
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> MatchingProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pid(self) -> int | None:
        return self._proc.pid

    @property
    def ended(self) -> bool:
        """Whether the stream reached its end (the child sent ``end``)."""
        return self._ended

    def post_feedback(self, fb: PoseFeedback | None) -> None:
        self._fb = fb

    def _recv(self) -> tuple[Any, ...]:
        t0 = time.perf_counter()
        try:
            while not self._data.poll(0.5):
                if not self._proc.is_alive() and not self._data.poll():
                    raise TagvioError(f"the matching process ended without a word (exit code "
                                      f"{self._proc.exitcode}); the run cannot go on")
            msg: tuple[Any, ...] = self._data.recv()
        except (EOFError, ConnectionError) as exc:
            self._proc.join(timeout=5.0)
            raise TagvioError(f"the matching process ended without a word (exit code {self._proc.exitcode}); "
                              "the run cannot go on") from exc
        finally:
            self.wait_ms += 1e3 * (time.perf_counter() - t0)
        if msg[0] == "error":
            self.close()
            raise _child_error(msg)
        return msg

    def _send(self, msg: tuple[Any, ...]) -> None:
        try:
            self._ctl.send(msg)
        except (BrokenPipeError, ConnectionError):
            self._recv()  # the child is gone: its error message, if it sent one, says why
            raise TagvioError("the matching process stopped listening") from None

    def items(self) -> Iterator[ImuSample | MeasuredFrame]:
        """IMU samples and measured frames in stream order (once)."""
        try:
            while not self._ended:
                msg = self._recv()
                if msg[0] == "end":
                    self._ended = True
                    self.stats = msg[2]
                    yield from msg[1]
                    return
                _, imus, mf, delta, stats = msg
                self.mirror.apply(delta)
                self.stats = stats
                yield from imus
                self.frames += 1
                yield _refreeze(mf)
                self._send(("ack", self.mirror.take_ops(), self._fb))
                self._fb = None
        except BaseException:
            self.close()
            raise

    def finish(self) -> MatchingFinal:
        """After the stream's end (and the estimator's ``finish``): the estimator's last map
        writes to the child, the final map back; the child then exits and is joined."""
        if self._final is not None:
            return self._final
        if not self._ended:
            raise TagvioError("MatchingProcess.finish: the stream has not ended (read items() to the end)")
        self._send(("finish", self.mirror.take_ops()))
        msg = self._recv()
        if msg[0] != "final":
            raise TagvioError(f"matching process: expected the final map, got {msg[0]!r}")
        self._final = msg[1]
        self.close()
        return msg[1]

    def finish_early(self, timeout_s: float = 5.0) -> MatchingFinal | None:
        """When the run stops before the stream's end (SIGINT, SIGTERM): the estimator's last map
        writes to the child, and its map back (the frames it measured meanwhile are dropped); the
        child then exits and is joined. None if it does not answer within ``timeout_s`` (or has
        failed): the caller goes on without the map."""
        if self._final is not None or self._closed:
            return self._final
        if self._ended:
            return self.finish()
        final: MatchingFinal | None = None
        try:
            self._ctl.send(("interrupt", self.mirror.take_ops()))
            deadline = time.perf_counter() + timeout_s
            while (left := deadline - time.perf_counter()) > 0 and self._data.poll(left):
                msg = self._data.recv()
                if msg[0] == "final":
                    final = self._final = msg[1]
                    break
                if msg[0] == "error":
                    break
        except (BrokenPipeError, EOFError, ConnectionError, OSError):
            final = None
        self.close()
        return final

    def close(self) -> None:
        """Stop the child (if still running) and join it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._proc.is_alive():
                self._ctl.send(("stop",))
        except (BrokenPipeError, ConnectionError, OSError):
            pass
        stop_process(self._proc, (self._ctl, self._data), grace_s=10.0)


def drive_process(proc: MatchingProcess, est: MovingHorizonEstimator,
                  mode: str = "tags+vo") -> Iterator[DrivenFrame]:
    """:func:`~tagvio.pipeline.vo.drive` with the matching side in ``proc``: ``est`` must use
    ``proc.mirror`` as its map (``vo_estimator(rig, tag_map, config, proc.mirror)``). After the
    last frame call ``est.finish()``, then ``proc.finish()`` for the final map."""
    if mode not in VO_MODES:
        raise ConfigError(f"drive_process: mode must be one of {', '.join(VO_MODES)}, got {mode!r}")
    yield from track(proc.items(), est, mode, None if mode == "tags" else proc.post_feedback)


