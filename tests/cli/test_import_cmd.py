"""``tagvio import tagslam`` end to end: TagSLAM's simplest shared case (test_16: one tag at a known
pose, four more estimated) imported, run with ``tagvio run``, and compared with TagSLAM's solution."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.evaluation.evaluate import EvaluationConfig, evaluate_trajectories
from tagvio.io.bag import BagSource, BagTopics
from tagvio.io.trajectory import Trajectory, read_trajectory


def test_import_then_run_test_16(tagslam_case, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    case = tagslam_case(16)
    imp, run = tmp_path / "imp", tmp_path / "run"
    bag = case / "tag_detections.bag"
    assert main(["import", "tagslam", str(case), "--out", str(imp), "--bag", str(bag)]) == 0
    printed = capsys.readouterr().out
    assert (
        f"tagvio import tagslam: wrote {imp / 'camchain.yaml'}, {imp / 'tags.yaml'}, {imp / 'run.yaml'}"
        in printed
    )
    assert "compare the trajectory with /tagslam/odom/body_cam_rig" in printed
    assert "tagslam_parameters.optimizer_mode (TagSLAM's optimizer" in printed
    # a second import into the same folder needs --force
    assert main(["import", "tagslam", str(case), "--out", str(imp)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (
        f"tagvio import: error: {imp}: camchain.yaml, tags.yaml, run.yaml already exist; "
        "choose another --out or pass --force"
    )

    assert main(["run", str(bag), "--config", str(imp / "run.yaml"), "--out", str(run)]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["states"] == 297 and summary["frames"] == 297
    est = read_trajectory(run / "trajectory.tum")
    gt = BagSource(
        case / "reference.bag",
        topics=BagTopics(imu="", images={}, tags={}, ground_truth="/tagslam/odom/body_cam_rig"),
    ).ground_truth()
    ref = Trajectory(gt.t_ns, gt.p_w_b, gt.q_w_b_xyzw)
    # the same world frame (TagSLAM's map): no alignment needed
    ev = evaluate_trajectories(est, ref, EvaluationConfig(align="none")).to_dict()
    assert ev["matched_poses"] == 297
    t = ev["ate"]["translation_m"]
    assert t["median"] < 0.03 and t["max"] < 0.15, t
    assert np.isfinite(t["rmse"])


def test_import_refuses_what_it_cannot_run(
    tagslam_case, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    case = tagslam_case(23)
    assert main(["import", "tagslam", str(case), "--out", str(tmp_path / "x")]) == 1
    err = capsys.readouterr().err
    assert (
        err.startswith("tagvio import: error: ") and "static cameras watching a moving tagged object" in err
    )
    assert not (tmp_path / "x").exists()
    assert main(["import", "tagslam", str(tmp_path / "nowhere"), "--out", str(tmp_path / "y")]) == 1
    assert capsys.readouterr().err.strip() == (
        f"tagvio import: error: {tmp_path / 'nowhere'}: not a folder; give the folder holding tagslam.yaml, "
        "cameras.yaml and camera_poses.yaml"
    )
