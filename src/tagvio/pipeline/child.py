"""A matching process started ahead of its run.

A spawned interpreter takes ~0.8 s to import what the matching side needs (OpenCV, gtsam, the
AprilTag binding, tagvio's frontend), and the run waited for it before its first frame. Started
(:class:`StartedChild`) as soon as a command knows it will need one (``tagvio run``
after reading its configuration, before importing the estimator), the child imports while the
parent imports and opens its input; the run then hands it its spec
(:class:`~tagvio.pipeline.vo_process.MatchingProcess` with ``child=``). Measured: EuRoC V1_01
micro ``--mode vo`` 1.39x -> 1.54x real time (docs/vo.md, Speed).

This module imports nothing heavy: the child's entry point imports the matching side itself.
"""

from __future__ import annotations

import multiprocessing as mp
import signal
from typing import Any

__all__ = ["StartedChild", "stop_process"]


class StartedChild:
    """A spawned matching process waiting for its spec, with the parent's ends of its two pipes
    (``data``: child to parent, ``ctl``: parent to child). Taken by one
    :class:`~tagvio.pipeline.vo_process.MatchingProcess` (:meth:`take`), which then owns it;
    :meth:`close` stops a child nobody took (idempotent, harmless after a take)."""

    def __init__(self, start_method: str = "spawn") -> None:
        ctx: Any = mp.get_context(start_method)
        self.start_method = start_method
        self.data, data_child = ctx.Pipe(duplex=False)
        ctl_child, self.ctl = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_entry, args=(data_child, ctl_child), name="tagvio-matching",
                                   daemon=True)
        # SIGINT/SIGTERM are the parent's to handle (it finishes the run and stops the child): the
        # child starts with them ignored (an ignored disposition survives the exec; Python then
        # installs no KeyboardInterrupt handler), so that one arriving before the child's own code
        # runs (Ctrl-C to the whole process group, ``timeout`` or systemd signalling every process)
        # cannot kill it or print a traceback from its start-up. The parent ignores them for the
        # few milliseconds of the start.
        previous = _ignore_stop_signals()
        try:
            self.process.start()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
        data_child.close()
        ctl_child.close()
        self._taken = False

    def take(self) -> tuple[Any, Any, Any]:
        """(process, data, ctl) for the one taker; raises if taken or closed already."""
        if self._taken:
            raise RuntimeError("StartedChild.take: this matching process was taken or closed already")
        self._taken = True
        return self.process, self.data, self.ctl

    @property
    def taken(self) -> bool:
        return self._taken

    def close(self) -> None:
        """Stop the child if nobody took it. It holds nothing yet (no spec, no input opened), so it
        is terminated at once rather than left to finish its imports (which a bad input's error
        would otherwise wait for)."""
        if self._taken:
            return
        self._taken = True
        stop_process(self.process, (self.ctl, self.data), grace_s=0.0)


def stop_process(process: Any, pipes: tuple[Any, ...], grace_s: float) -> None:
    """Close the parent's ``pipes`` to ``process`` (a child blocked on one then gets a broken
    pipe or EOF and ends), give it ``grace_s`` to exit, then kill it (SIGKILL: the matching
    process ignores SIGTERM, which is the parent's to handle)."""
    for c in pipes:
        c.close()
    process.join(timeout=grace_s)
    if process.is_alive():
        process.kill()
        process.join()


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _ignore_stop_signals() -> dict[int, Any]:
    """Ignore SIGINT and SIGTERM (main thread only: Python's rule); the previous handlers."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    previous: dict[int, Any] = {}
    for sig in _STOP_SIGNALS:
        h = signal.getsignal(sig)
        previous[sig] = h if h is not None else signal.SIG_DFL
        signal.signal(sig, signal.SIG_IGN)
    return previous


def _entry(data: Any, ctl: Any) -> None:
    # before the imports: Ctrl-C and SIGTERM are the parent's (it finishes the run and stops us)
    for sig in _STOP_SIGNALS:
        signal.signal(sig, signal.SIG_IGN)
    from tagvio.pipeline.matching_child import child_main

    child_main(data, ctl)
