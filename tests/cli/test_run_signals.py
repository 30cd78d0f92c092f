"""``tagvio run`` stopped by SIGTERM or SIGINT (a process manager, ``timeout``, ``docker stop``, a
ROS launch, Ctrl-C): the outputs are finished, the map written, no child left, no traceback.

Each test starts ``tagvio run`` as a process of its own session on a simulated recording with
rendered images (tags detected in the matching process), waits for the first states in
``states.csv`` and signals the whole process group, as a terminal's Ctrl-C and ``timeout`` do.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.io.tagmap import read_tag_map
from tagvio.io.trajectory import read_trajectory
from tagvio.mapping.ply import read_ply

SRC = Path(__file__).resolve().parents[2] / "src"


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 s of the default scenario with rendered images and no recorded detections (a run is
    stopped long before its end)."""
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "rendered5"
    simulate(load_scenario("default"), out, duration_s=5.0, seed=2, render=True, detections=False)
    return out


def _children(pid: int) -> set[int]:
    """Processes whose parent is ``pid`` (from /proc)."""
    kids: set[int] = set()
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(d.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return "?"


def _left_behind(pids: set[int], wait_s: float = 10.0) -> set[int]:
    """Those of ``pids`` still alive after up to ``wait_s`` (a process ending on its parent's exit
    needs a moment to see it)."""
    deadline = time.monotonic() + wait_s
    while (alive := {p for p in pids if _alive(p)}) and time.monotonic() < deadline:
        time.sleep(0.1)
    return alive


def _state_lines(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _sigint_default() -> None:
    """The child's SIGINT as a terminal gives it, also where pytest runs with SIGINT ignored (a CI
    script's background job, nohup): tagvio keeps an inherited ignored SIGINT ignored
    (tests/pipeline/test_stop.py)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _run_and_signal(data: Path, out: Path, mode: str, sig: int, times: int) -> tuple[int, str, int, set[int]]:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tagvio.cli.main", "run", str(data), "--out", str(out), "--mode", mode],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
        preexec_fn=_sigint_default)
    try:
        while _state_lines(out / "states.csv") < 1:  # the first states are written
            if proc.poll() is not None:
                pytest.fail(f"the run ended before its first state: {proc.communicate()}")
            time.sleep(0.05)
        kids = _children(proc.pid)
        at_signal = _state_lines(out / "states.csv")
        for _ in range(times):  # to the whole group, as Ctrl-C in a terminal and `timeout` do
            os.killpg(proc.pid, sig)
            time.sleep(0.05)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    return proc.returncode, err, at_signal, kids


@pytest.mark.parametrize(("mode", "sig", "times"), [
    ("tags", signal.SIGTERM, 1),
    ("tags", signal.SIGINT, 1),
    ("tags+vo", signal.SIGTERM, 1),
    ("tags+vo", signal.SIGINT, 3),  # three Ctrl-C in a row
])
def test_a_signal_finishes_every_output(rendered: Path, tmp_path: Path, mode: str, sig: int,
                                        times: int) -> None:
    out = tmp_path / "run"
    code, err, at_signal, kids = _run_and_signal(rendered, out, mode, sig, times)
    name = signal.Signals(sig).name
    assert code == 128 + sig, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert f"tagvio run: interrupted: {name} received (exit code {128 + sig})" in err
    # the matching process is gone; multiprocessing's resource tracker ends on the parent's exit
    assert kids and not _left_behind(kids), [_cmdline(k) for k in _left_behind(kids)]

    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["reason"] == f"{name} received"
    assert 0 < s["frames"] < 101  # stopped before the end of the 5 s at 20 Hz
    # the window was finished: every state of the run is in trajectory.tum, up to the newest one
    traj = read_trajectory(out / "trajectory.tum")
    online = read_trajectory(out / "trajectory_online.tum")
    assert len(traj) == s["states"] > at_signal
    assert len(online) == s["online_states"] and traj.t_ns[-1] == online.t_ns[-1]
    assert len((out / "states.csv").read_text().splitlines()) == 1 + s["states"]
    assert len((out / "timing.csv").read_text().splitlines()) == 1 + s["frames"]
    assert [c.name for c in read_kalibr_camchain(out / "calibration.yaml")] == ["cam0"]
    assert len(read_tag_map(out / "tags_estimated.yaml")) > 0
    assert s["ate"]["matched"] == s["states"] and s["ate"]["translation_m"]["rmse"] < 0.01
    if mode == "tags+vo":  # the map points: the matching process's map when the run stopped
        pts = read_ply(out / "map.ply")
        by_state = s["map"]["by_state"]  # candidates have no position yet
        assert len(pts.ids) == by_state["tracked"] + by_state.get("triangulated", 0) > 50
        assert np.all(np.isfinite(pts.xyz))
    else:
        assert not (out / "map.ply").exists()
