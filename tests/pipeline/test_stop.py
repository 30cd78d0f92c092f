"""StopRequest and the signal handlers of ``tagvio run`` (pipeline/stop.py); a run stopped by its
StopRequest finishes its outputs and returns ``interrupted``."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tagvio.io.trajectory import read_trajectory
from tagvio.pipeline import stop as stop_module
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run
from tagvio.pipeline.stop import StopRequest, exit_code_for_signal, handle_stop_signals

from . import synthetic
from .fakes import FakeEstimator


def test_exit_codes_follow_the_shell() -> None:
    assert exit_code_for_signal(signal.SIGINT) == 130 and exit_code_for_signal(signal.SIGTERM) == 143


@pytest.fixture
def sigint_default() -> Iterator[None]:
    """SIGINT with Python's own handler, also where pytest inherited it ignored (a CI script's
    background job, nohup: tagvio then keeps ignoring it, tested below)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("sigint_default")
def test_the_first_signal_requests_a_burst_is_absorbed_a_late_one_forces(
        monkeypatch: pytest.MonkeyPatch) -> None:
    said: list[str] = []
    stop = StopRequest()
    with handle_stop_signals(stop, say=said.append):
        os.kill(os.getpid(), signal.SIGTERM)  # Python runs the handler before the next bytecode
        assert stop.requested and stop.signum == signal.SIGTERM and stop.reason == "SIGTERM received"
        os.kill(os.getpid(), signal.SIGINT)  # within FORCE_AFTER_S: absorbed
        assert not stop.forced and stop.reason == "SIGTERM received"
        monkeypatch.setattr(stop_module, "FORCE_AFTER_S", 0.0)  # the run is stuck in a long step
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert stop.forced and stop.finishing
        os.kill(os.getpid(), signal.SIGINT)  # finishing: ignored
    assert said == ["\ntagvio run: SIGTERM: stopping, finishing the outputs (again after 3 s to stop at "
                    "once)\n",
                    "tagvio run: SIGINT: still finishing the outputs, a few seconds\n",
                    "tagvio run: SIGINT: still finishing the outputs, a few seconds\n"]
    # after a stop the process is ending: both stay ignored
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN == signal.getsignal(signal.SIGTERM)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def test_handlers_are_restored_when_nothing_was_requested() -> None:
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with handle_stop_signals(StopRequest(), say=lambda _: None):
        assert signal.getsignal(signal.SIGTERM) not in before
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def test_an_inherited_ignored_sigint_stays_ignored() -> None:
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # nohup, a script's background job
    try:
        with handle_stop_signals(StopRequest(), say=lambda _: None):
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_stopped_run_finishes_its_outputs_and_returns(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds")
    stop = StopRequest()
    made: list[FakeEstimator] = []

    def factory(rig: Any, tag_map: Any, config: Any) -> FakeEstimator:
        def on_frame(k: int) -> None:
            if k == 9:
                stop.request("stopped by the caller")

        est = FakeEstimator(rig, tag_map, config, on_frame=on_frame)
        made.append(est)
        return est

    res = run(data, tmp_path / "out", estimator_factory=factory, stop=stop)
    assert res.status == "interrupted" and res.summary["reason"] == "stopped by the caller"
    assert made[0].finished and len(made[0].frames) == 10  # the frame it was on, then the window
    assert stop.finishing
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["frames"] == 10 and s["states"] == 10
    assert len(read_trajectory(tmp_path / "out" / "trajectory.tum")) == 10


def test_a_full_batch_stopped_while_collecting_is_not_solved(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds")
    stop = StopRequest()
    solved: list[int] = []

    def progress(info: Any) -> None:
        if info.frames == 5:
            stop.request("stopped by the caller")

    def solver(*args: Any) -> Any:
        solved.append(1)
        raise AssertionError("not to be called")

    cfg = RunConfig().with_overrides(full_batch=True)
    res = run(data, tmp_path / "out", cfg, progress=progress, batch_solver=solver, stop=stop)
    assert not solved and res.status == "interrupted" and res.summary["states"] == 0
    assert res.summary["frames"] == 5
    notes = res.summary["notes"]
    assert "the full batch was not solved: stopped while collecting frames (5 collected)" in notes


def test_a_stop_before_the_run_starts_writes_nothing(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds")
    stop = StopRequest()
    stop.request("stopped by the caller")
    with pytest.raises(KeyboardInterrupt):
        run(data, tmp_path / "out", estimator_factory=lambda *a: FakeEstimator(*a), stop=stop)
    assert not (tmp_path / "out").exists()
