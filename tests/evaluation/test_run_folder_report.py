"""Run folders are read completely, and report.html is self-contained and compares runs."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest
from run_synth import make_run

from tagvio.errors import EvaluationError
from tagvio.evaluation import evaluate_trajectories
from tagvio.evaluation.report import write_report
from tagvio.evaluation.run_folder import find_reference, read_ply_points, read_run_folder
from tagvio.io.trajectory import read_trajectory


def test_read_run_folder(tmp_path: Path) -> None:
    d, ref = make_run(tmp_path, "run_a", ply="binary")
    run = read_run_folder(d)
    assert run.name == "run_a" and run.notes == []
    assert run.trajectory is not None and len(run.trajectory) == 320
    assert run.trajectory_online is not None
    assert run.timing is not None and list(run.timing) == [
        "frontend",
        "build",
        "optimization",
        "marginalization",
        "estimator",
        "total",
    ]
    assert run.states is not None and run.states.shape == (320, 17)
    assert run.map_points is not None and run.map_points.shape == (30, 3)
    gt = find_reference(d, run.summary)
    assert gt == d / "../gt.csv"
    np.testing.assert_array_equal(read_trajectory(gt).t_ns, ref.t_ns)


def test_ply_ascii_and_binary_agree(tmp_path: Path) -> None:
    a, _ = make_run(tmp_path, "a", seed=1, ply="ascii")
    b, _ = make_run(tmp_path, "b", seed=1, ply="binary")
    np.testing.assert_allclose(read_ply_points(a / "map.ply"), read_ply_points(b / "map.ply"), rtol=1e-6)
    (tmp_path / "bad.ply").write_text("hello")
    with pytest.raises(EvaluationError, match="not a PLY file"):
        read_ply_points(tmp_path / "bad.ply")


def test_reference_keys_and_dataset_folders(tmp_path: Path) -> None:
    ds = tmp_path / "dataset" / "mav0" / "state_groundtruth_estimate0"
    ds.mkdir(parents=True)
    (ds / "data.csv").write_text("")
    assert find_reference(tmp_path, {"input": {"ground_truth": str(tmp_path / "dataset")}}) == ds / "data.csv"
    assert find_reference(tmp_path, {"frames": 3}) is None


def test_missing_files_are_noted_and_empty_folder_is_an_error(tmp_path: Path) -> None:
    d, _ = make_run(tmp_path, "run", ply=None)
    for f in ("timing.csv", "states.csv", "summary.json", "trajectory_online.tum"):
        (d / f).unlink()
    run = read_run_folder(d)
    assert run.timing is None and run.states is None and run.map_points is None
    assert {n.split(":")[0] for n in run.notes} == {
        "timing.csv",
        "states.csv",
        "summary.json",
        "trajectory_online.tum",
    }
    (tmp_path / "empty").mkdir()
    with pytest.raises(
        EvaluationError, match=r"neither a readable trajectory\.tum nor trajectory_online\.tum"
    ):
        read_run_folder(tmp_path / "empty")


def _images(html: str) -> list[bytes]:
    return [base64.b64decode(m) for m in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html)]


def test_report_of_two_runs(tmp_path: Path) -> None:
    da, ref = make_run(tmp_path, "tags_only", seed=0)
    db, _ = make_run(tmp_path, "tags_vo", seed=1, ply=None)
    runs = [read_run_folder(da), read_run_folder(db)]
    out, evals = write_report(runs, tmp_path / "report.html", [ref, ref], title="compare", dpi=40)
    html = out.read_text()
    # self-contained: no scripts, no linked images or style sheets
    assert "<script" not in html and 'src="http' not in html and "<link" not in html
    imgs = _images(html)
    assert len(imgs) >= 10 and all(i[:4] == b"\x89PNG" for i in imgs)
    for name in ("tags_only (smoothed)", "tags_only (online)", "tags_vo (smoothed)"):
        assert name in html
    ev = evaluate_trajectories(runs[0].best_trajectory, ref)
    assert f"{ev.ate.trans.rmse:.4g}" in html
    assert evals[0].smoothed is not None and evals[0].smoothed.ate.trans.rmse == ev.ate.trans.rmse
    assert evals[1].smoothed is not None and evals[1].smoothed.ate.trans.rmse > ev.ate.trans.rmse
    assert "real_time_factor" in html and "Timing" in html


def test_report_without_ground_truth(tmp_path: Path) -> None:
    d, _ = make_run(tmp_path, "run", reference_key=None)
    out, evals = write_report([read_run_folder(d)], tmp_path / "r.html", [None], dpi=40)
    html = out.read_text()
    assert "no ground truth" in html and len(_images(html)) >= 3
    assert evals[0].smoothed is None
    with pytest.raises(EvaluationError, match="no run folders"):
        write_report([], tmp_path / "x.html", [])
    json.dumps([e.problems for e in evals])
