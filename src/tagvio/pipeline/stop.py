"""Stopping a run early and finishing its outputs (SIGINT, SIGTERM, or a caller's request).

A :class:`StopRequest` is set from a signal handler (the CLI installs one for SIGINT and SIGTERM:
Ctrl-C, ``timeout``, ``docker stop``, a process manager, a ROS launch) or from another thread.
The run loop (:func:`~tagvio.pipeline.runner.run`) checks it after every record: it then stops
reading, finishes the estimator's window (every state written), writes the static parameters,
the map (visual odometry modes) and ``summary.json`` with ``status: "interrupted"``, and returns
normally. Nothing in here prints or installs handlers by itself.

:func:`handle_stop_signals` (used by ``tagvio run``) installs the handlers for the time of a run:

- the first signal requests the stop;
- more within :data:`FORCE_AFTER_S` of it (a burst of Ctrl-C), or once the run is finishing its
  outputs (a few seconds at most), are ignored: they cannot break the files being written, lose
  the map or leave a child behind;
- one later than that while the run has still not begun finishing (it is stuck in a long step)
  forces the stop at once (:class:`KeyboardInterrupt` in the loop: what is written so far is
  kept, the summary says ``interrupted``).
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ["FORCE_AFTER_S", "STOP_SIGNALS", "StopRequest", "exit_code_for_signal", "handle_stop_signals"]

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
FORCE_AFTER_S = 3.0  # (s) a repeated signal forces the stop only this long after the first


def exit_code_for_signal(signum: int) -> int:
    """The shell's convention for a process ended by a signal: 128 + its number (SIGINT 130,
    SIGTERM 143)."""
    return 128 + int(signum)


class StopRequest:
    """A request to stop a run early (thread-safe; safe to set from a signal handler).

    ``signum`` is the signal that asked (None for a programmatic :meth:`request`); ``forced``
    becomes True when a second request came before the run began finishing."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum: int | None = None
        self.reason: str | None = None
        self.finishing = False  # set by the run once it has stopped reading and writes its outputs
        self.forced = False
        self.requested_at: float | None = None  # time.monotonic() of the request

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def request(self, reason: str = "stop requested", signum: int | None = None) -> None:
        """Ask the run to stop after the record it is on (idempotent: the first reason stays)."""
        if not self._event.is_set():
            self.reason, self.signum = reason, signum
            self.requested_at = time.monotonic()
            self._event.set()

    def begin_finishing(self) -> None:
        """The run has stopped reading and is writing its outputs."""
        self.finishing = True


def _write_stderr(text: str) -> None:
    try:  # os.write: safe in a signal handler, unlike sys.stderr (which may be mid-write)
        os.write(2, text.encode())
    except OSError:
        pass


@contextmanager
def handle_stop_signals(stop: StopRequest, prog: str = "tagvio run",
                        say: Callable[[str], None] = _write_stderr) -> Iterator[StopRequest]:
    """Install SIGINT/SIGTERM handlers that drive ``stop`` (module docstring) for the ``with``
    block, and restore the previous handlers after it (after a stop: ignore them, the process
    is ending). A SIGINT that the process inherited as
    ignored (``nohup``, a background job of a script) stays ignored. Only in the main thread
    (Python's rule for signal handlers); elsewhere nothing is installed."""
    if threading.current_thread() is not threading.main_thread():
        yield stop
        return

    def handler(signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if not stop.requested:
            stop.request(f"{name} received", signum)
            say(f"\n{prog}: {name}: stopping, finishing the outputs (again after 3 s to stop at once)\n")
            return
        waited = time.monotonic() - (stop.requested_at or 0.0)
        if stop.finishing or waited < FORCE_AFTER_S:
            say(f"{prog}: {name}: still finishing the outputs, a few seconds\n")
            return
        stop.forced = True
        stop.begin_finishing()  # from here on, further signals are ignored
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    for sig in STOP_SIGNALS:
        current = signal.getsignal(sig)
        if sig == signal.SIGINT and current == signal.SIG_IGN:
            continue
        previous[sig] = current
        signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for signum, h in previous.items():
            # after a stop the process is ending: a late Ctrl-C must not break its exit (the
            # summary being printed, the interpreter joining what is left)
            restored = h if h is not None else signal.SIG_DFL
            signal.signal(signum, signal.SIG_IGN if stop.requested else restored)
