"""``tagvio run`` gives byte-identical outputs run after run, in every mode and with one or two
cameras (issue 18.7: ``--mode vo --cameras cam0,cam1`` on the simulator's ``stereo`` gave an
online ATE of 3.4, 3.4 and 2.4 mm in three runs). Default settings: the matching side in a process
of its own, feedback lag 1. The two runs differ in everything a run may not depend on: one in this
process, the other through the command line in a fresh interpreter, with other string hash seeds
(set and dict orders of names differ) in both processes of each."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run

OUTPUTS = ("trajectory.tum", "trajectory_online.tum", "states.csv", "tags_estimated.yaml", "calibration.yaml")


@pytest.fixture(scope="module")
def stereo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "stereo"
    simulate(load_scenario("stereo"), out, duration_s=1.5, seed=2, render=True, detections=False)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("cameras", ["cam0", "cam0,cam1"])
@pytest.mark.parametrize("mode", ["tags", "tags+vo", "vo"])
def test_runs_are_byte_identical(stereo: Path, tmp_path: Path, mode: str, cameras: str,
                                 monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PYTHONHASHSEED", "1")  # the matching process of the run in this process
    a = run(stereo, tmp_path / "a", RunConfig().with_overrides(mode=mode, cameras=cameras.split(",")))
    assert a.status == "complete" and a.summary["states"] > 20
    env = {**os.environ, "PYTHONHASHSEED": "2", "PYTHONPATH": os.pathsep.join(sys.path)}
    subprocess.run([sys.executable, "-m", "tagvio", "run", str(stereo), "--mode", mode, "--cameras", cameras,
                    "--out", str(tmp_path / "b"), "--quiet"], env=env, check=True, capture_output=True)
    names = OUTPUTS + (("map.ply",) if mode != "tags" else ())
    for name in names:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
