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
    assert (
        "then: tagvio evaluate RUN/trajectory.tum TAGSLAM_OUTPUT.bag --ref-topic /tagslam/odom/body_cam_rig"
        in printed
    )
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
    import shutil

    case = tmp_path / "case"
    shutil.copytree(tagslam_case(23), case, ignore=shutil.ignore_patterns("*.bag"))
    # test_23's static camera watching the board, the board made static: nothing moves
    text = (case / "tagslam.yaml").read_text()
    (case / "tagslam.yaml").write_text(text.replace("is_static: false", "is_static: true"))
    assert main(["import", "tagslam", str(case), "--out", str(tmp_path / "x")]) == 1
    assert capsys.readouterr().err.strip() == (
        f"tagvio import: error: {case / 'cameras.yaml'}: every camera is on a static body (rig), and no "
        "moving body has tags (nor is the default_body): nothing moves that tagvio could estimate; give "
        "the moving body its tags in tagslam.yaml"
    )
    assert not (tmp_path / "x").exists()
    assert main(["import", "tagslam", str(tmp_path / "nowhere"), "--out", str(tmp_path / "y")]) == 1
    assert capsys.readouterr().err.strip() == (
        f"tagvio import: error: {tmp_path / 'nowhere'}: not a folder; give the folder holding tagslam.yaml, "
        "cameras.yaml and camera_poses.yaml"
    )


def test_per_tag_sizes_reach_the_estimated_tags_test_21(tagslam_case, tmp_path: Path) -> None:
    """test_21's tags 100-108 are 0.10 m, the default 0.16 m: imported as estimator.tag_sizes_m, the
    tags tagvio estimates from cam0 (the camera with a known pose) land within 1 cm of TagSLAM's
    solution (with 0.16 m for all, tag 104 lands 0.5 m off: measured once)."""
    import yaml

    from tagvio.geometry.lie import se3_from_pos_quat_xyzw
    from tagvio.io.bag_topics import open_reader
    from tagvio.io.tagmap import read_tag_map

    case = tagslam_case(21)
    imp, run = tmp_path / "imp", tmp_path / "run"
    bag = case / "tag_detections.bag"
    assert main(["import", "tagslam", str(case), "--out", str(imp), "--bag", str(bag), "--no-odometry"]) == 0
    d = yaml.safe_load((imp / "run.yaml").read_text())
    assert d["estimator"]["tag_sizes_m"] == {i: 0.1 for i in range(100, 109)}
    # one camera (cam0, whose pose is known): the other cameras' extrinsics are another test's subject
    d["cameras"] = ["cam0"]
    d["estimator"].pop("extrinsics_unknown")
    d["source"]["topics"]["tags"] = {"cam0": d["source"]["topics"]["tags"]["cam0"]}
    (imp / "cam0.yaml").write_text(yaml.safe_dump(d))
    assert main(["run", str(bag), "--config", str(imp / "cam0.yaml"), "--out", str(run)]) == 0
    ref: dict[tuple[str, str], np.ndarray] = {}
    with open_reader(case / "reference.bag") as r:
        for conn, _, raw in r.messages():
            if conn.topic == "/tf":
                for tr in r.deserialize(raw, conn.msgtype).transforms:
                    t, q = tr.transform.translation, tr.transform.rotation
                    ref[(tr.header.frame_id, tr.child_frame_id)] = se3_from_pos_quat_xyzw(
                        [t.x, t.y, t.z], [q.x, q.y, q.z, q.w]
                    )
    small = [t for t in read_tag_map(run / "tags_estimated.yaml").tags if 100 <= t.tag_id <= 108]
    assert len(small) >= 3 and all(t.size == 0.1 for t in small)
    for t in small:
        T_ref = ref[("map", "house")] @ ref[("house", f"tag_{t.tag_id}")]
        assert np.linalg.norm(t.T_m_t[:3, 3] - T_ref[:3, 3]) < 0.01, t.tag_id
