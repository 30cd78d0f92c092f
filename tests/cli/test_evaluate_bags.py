"""``tagvio evaluate`` with bags as EST and REF (--est-topic/--ref-topic), against evo 1.38 as the
oracle: evo's bag reader, association, SE(3) alignment, APE and RPE on the same bags give the numbers
``tagvio evaluate`` prints and writes."""

from __future__ import annotations

import copy
import importlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.bag_poses import read_bag_trajectory
from tagvio.io.bag_topics import BagTopics
from tagvio.io.bag_writer import BagWriter
from tagvio.io.records import GroundTruth
from tagvio.io.trajectory import Trajectory, write_trajectory


@pytest.fixture(scope="module")
def evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    home = tmp_path_factory.mktemp("evo_home")
    old = os.environ.get("HOME")
    os.environ["HOME"] = str(home)
    try:
        mods = {
            n.rsplit(".", 1)[1]: importlib.import_module(n)
            for n in ("evo.core.sync", "evo.core.metrics", "evo.tools.file_interface")
        }
    except ImportError as exc:
        pytest.skip(f"evo is not importable ({exc})")
    finally:
        if old is not None:
            os.environ["HOME"] = old
    return mods


def _evo_numbers(evo: Any, est: Any, ref: Any) -> dict[str, float]:
    """evo_ape/evo_rpe's defaults (max_diff 0.01 s, SE(3) alignment, RPE delta 1 m) on two trajectories."""
    m = evo["metrics"]
    r, e = evo["sync"].associate_trajectories(ref, est, max_diff=0.01)
    e = copy.deepcopy(e)
    e.align(r, correct_scale=False)
    ape = m.APE(m.PoseRelation.translation_part)
    ape.process_data((r, e))
    ape_rot = m.APE(m.PoseRelation.rotation_angle_deg)
    ape_rot.process_data((r, e))
    rpe = m.RPE(m.PoseRelation.translation_part, 1.0, m.Unit.meters, 0.1, False)
    rpe.process_data((r, e))
    return {
        "n": r.num_poses,
        "ate": ape.get_statistic(m.StatisticsType.rmse),
        "ate_max": ape.get_statistic(m.StatisticsType.max),
        "ate_rot": ape_rot.get_statistic(m.StatisticsType.rmse),
        "rpe": rpe.get_statistic(m.StatisticsType.rmse),
    }


def _evo_bag(evo: Any, path: Path, topic: str) -> Any:
    from rosbags.rosbag1 import Reader as Reader1
    from rosbags.rosbag2 import Reader as Reader2

    reader = (Reader1 if path.suffix == ".bag" else Reader2)(path)
    reader.open()
    try:
        return evo["file_interface"].read_bag_trajectory(reader, topic)
    finally:
        reader.close()


def _check(d: dict[str, Any], ev: dict[str, float]) -> None:
    assert d["matched_poses"] == ev["n"]
    assert d["ate"]["translation_m"]["rmse"] == pytest.approx(ev["ate"], abs=1e-9)
    assert d["ate"]["translation_m"]["max"] == pytest.approx(ev["ate_max"], abs=1e-9)
    assert d["ate"]["rotation_deg"]["rmse"] == pytest.approx(ev["ate_rot"], abs=1e-7)
    assert d["rpe"]["translation_m"]["rmse"] == pytest.approx(ev["rpe"], abs=1e-9)


def _motion(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = 1_700_000_000_000_000_000 + np.cumsum(rng.integers(45_000_000, 55_000_000, n)).astype(np.int64)
    s = (t - t[0]) * 1e-9
    T = se3_from_rt(
        so3_exp(np.stack([0.1 * np.sin(s), 0 * s, 0.3 * s], 1)),
        np.stack([4 * np.cos(0.3 * s), 3 * np.sin(0.3 * s), 0.1 * s], 1),
    )
    return t, T


def _write_gt_bag(path: Path, t: np.ndarray, T: np.ndarray, fmt: str, kind: str, topic: str) -> Path:
    tr = Trajectory.from_matrices(t, T)
    n = len(tr)
    nan3 = np.full((n, 3), np.nan)
    with BagWriter(path, fmt, BagTopics(ground_truth=topic), ground_truth_type=kind) as w:  # type: ignore[arg-type]
        w.write_ground_truth(GroundTruth(tr.t_ns, tr.p, tr.q_xyzw, np.zeros((n, 3)), nan3, nan3))
    return path


def test_bags_as_est_and_ref_give_evo_numbers(
    evo: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    t, T = _motion(500, 0)
    rng = np.random.default_rng(1)
    G = se3_from_rt(so3_exp(np.array([0.0, 0.0, 0.7])), np.array([1.0, -2.0, 0.3]))
    keep = np.sort(rng.choice(500, 350, replace=False))
    T_est = (
        G
        @ T[keep]
        @ se3_exp(np.concatenate([rng.normal(0, 0.01, (350, 3)), rng.normal(0, 0.04, (350, 3))], 1))
    )
    t_est = t[keep] + rng.integers(-4_000_000, 4_000_000, 350)
    ref = _write_gt_bag(tmp_path / "ref.bag", t, T, "rosbag1", "odometry", "/vicon/odom")
    est = _write_gt_bag(tmp_path / "est", t_est, T_est, "rosbag2", "pose", "/estimator/pose")
    ev = _evo_numbers(evo, _evo_bag(evo, est, "/estimator/pose"), _evo_bag(evo, ref, "/vicon/odom"))
    js = tmp_path / "r.json"
    args = ["evaluate", str(est), str(ref), "--est-topic", "/estimator/pose", "--ref-topic", "/vicon/odom"]
    assert main([*args, "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("est:/estimator/pose: 350 of 350 poses matched with 500 reference poses")
    d = json.loads(js.read_text())
    _check(d, ev)
    assert (d["estimate_topic"], d["reference_topic"]) == ("/estimator/pose", "/vicon/odom")
    assert 0.02 < ev["ate"] < 0.1
    # the same poses as a TUM file against the bag: the same numbers; the bag against itself: ATE 0
    write_trajectory(tmp_path / "est.tum", read_bag_trajectory(est, None)[0], "tum")
    assert main(["evaluate", str(tmp_path / "est.tum"), str(ref), "--json", str(js)]) == 0
    _check(json.loads(js.read_text()), ev)
    assert main(["evaluate", str(ref), str(ref), "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert d["matched_poses"] == 500 and d["ate"]["translation_m"]["max"] < 1e-12


def test_topic_and_format_options_are_checked(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    t, T = _motion(50, 2)
    ref = _write_gt_bag(tmp_path / "ref.bag", t, T, "rosbag1", "transform", "/gt")
    write_trajectory(tmp_path / "est.tum", Trajectory.from_matrices(t, T), "tum")
    est = str(tmp_path / "est.tum")
    assert main(["evaluate", est, str(ref), "--est-topic", "/gt"]) == 1
    assert capsys.readouterr().err == (
        f"tagvio evaluate: error: --est-topic /gt: {est} is not a bag (a .bag file, a ROS 2 bag folder or a "
        ".db3/.mcap file); leave the option out for a trajectory file\n"
    )
    assert main(["evaluate", est, str(ref), "--format", "tum"]) == 1
    assert capsys.readouterr().err == (
        f"tagvio evaluate: error: {ref} is a bag: --ref-format/--format are for trajectory files; choose its "
        "pose topic with --ref-topic\n"
    )
    assert main(["evaluate", est, str(ref), "--ref-topic", "/odom"]) == 1
    assert capsys.readouterr().err == (
        f"tagvio evaluate: error: {ref}: no topic '/odom'; pose topics there (--ref-topic): /gt "
        "(geometry_msgs/TransformStamped, 50)\n"
    )


def test_tagslam_reference_bag(
    evo: Any, tagslam_case: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = tagslam_case(2) / "reference.bag"
    js = tmp_path / "r.json"
    # TagSLAM's /tf map -> rig against its odometry of the rig body: the same poses, ATE 0
    assert main(["evaluate", str(bag), str(bag), "--est-topic", "/tf:map.rig", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert out.startswith("reference.bag:/tf:map.rig: 461 of 461 poses matched with 461 reference poses")
    d = json.loads(js.read_text())
    assert d["reference_topic"] == "/tagslam/odom/body_rig"
    assert d["ate"]["translation_m"]["max"] < 1e-12 and d["ate"]["rotation_deg"]["max"] < 1e-5
    # a perturbed copy as a TUM file against the bag: evo's numbers
    odom, _ = read_bag_trajectory(bag, "/tagslam/odom/body_rig")
    rng = np.random.default_rng(4)
    xi = np.concatenate([rng.normal(0, 0.01, (len(odom), 3)), rng.normal(0, 0.02, (len(odom), 3))], 1)
    noisy = Trajectory.from_matrices(odom.t_ns + 1_000_000, odom.matrices() @ se3_exp(xi))
    write_trajectory(tmp_path / "est.tum", noisy, "tum")
    ev = _evo_numbers(
        evo,
        evo["file_interface"].read_tum_trajectory_file(str(tmp_path / "est.tum")),
        _evo_bag(evo, bag, "/tagslam/odom/body_rig"),
    )
    assert main(["evaluate", str(tmp_path / "est.tum"), str(bag), "--json", str(js)]) == 0
    _check(json.loads(js.read_text()), ev)
    assert ev["n"] == 461 and 0.01 < ev["ate"] < 0.05


def test_tagslam_tf_with_a_repeated_stamp(
    evo: Any, tagslam_case: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """TagSLAM publishes its last map -> rig transform twice (the same stamp): kept as evo keeps it,
    with a warning; a perturbed copy (the two copies then differ) gives evo's numbers."""
    bag = tagslam_case(8) / "reference.bag"
    js = tmp_path / "r.json"
    assert main(["evaluate", str(bag), str(bag), "--est-topic", "/tf:map.rig", "--json", str(js)]) == 0
    captured = capsys.readouterr()
    assert captured.err == (
        f"warning: {bag}:/tf:map.rig: 1 pose(s) repeat an earlier timestamp; kept in file order, as evo "
        "keeps them (--on-disorder sort or drop to remove them, error to refuse the file)\n"
    )
    assert captured.out.startswith("reference.bag:/tf:map.rig: 158 of 159 poses matched with 158 reference")
    d = json.loads(js.read_text())
    assert d["ate"]["translation_m"]["max"] < 1e-12
    assert d["time_order"]["estimate"] == {
        "poses_read": 159,
        "poses_kept": 159,
        "repeated": 1,
        "backwards": 0,
        "action": "kept",
    }
    tf, _ = read_bag_trajectory(bag, "/tf:map.rig", on_disorder="keep")
    rng = np.random.default_rng(8)
    xi = np.concatenate([rng.normal(0, 0.01, (len(tf), 3)), rng.normal(0, 0.02, (len(tf), 3))], 1)
    noisy = Trajectory.from_matrices(tf.t_ns, tf.matrices() @ se3_exp(xi))
    est = tmp_path / "est.tum"  # written row by row: tagvio's writer refuses a repeated stamp
    est.write_text(
        "".join(
            f"{t // 10**9}.{t % 10**9:09d} " + " ".join(repr(float(v)) for v in (*p, *q)) + "\n"
            for t, p, q in zip(noisy.t_ns.tolist(), noisy.p, noisy.q_xyzw)
        )
    )
    ev = _evo_numbers(
        evo,
        evo["file_interface"].read_tum_trajectory_file(str(est)),
        _evo_bag(evo, bag, "/tagslam/odom/body_rig"),
    )
    assert main(["evaluate", str(est), str(bag), "--json", str(js)]) == 0
    _check(json.loads(js.read_text()), ev)
    assert ev["n"] == 158
    # sorted instead: one copy of the repeated pose is kept
    assert main(["evaluate", str(est), str(bag), "--on-disorder", "sort", "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    assert (d["estimate_poses"], d["matched_poses"]) == (158, 158)


def _two_topic_bag(path: Path, ref: Trajectory, est: Trajectory) -> Path:
    """A ROS 1 bag with the reference as nav_msgs/Odometry on /gt and the estimate as PoseStamped on
    /est (as evo_ape bag takes both from one bag)."""
    from rosbags.rosbag1 import Writer

    from tagvio.io.bag_msgs import make_typestore

    store = make_typestore(1)
    T = store.types

    def pose(p: Any, q: Any) -> Any:
        return T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )

    def header(t: int) -> Any:
        stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="map")

    zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    rows = [(int(t), "gt", p, q) for t, p, q in zip(ref.t_ns, ref.p, ref.q_xyzw)]
    rows += [(int(t), "est", p, q) for t, p, q in zip(est.t_ns, est.p, est.q_xyzw)]
    with Writer(path) as w:
        c_gt = w.add_connection("/gt", "nav_msgs/msg/Odometry", typestore=store)
        c_est = w.add_connection("/est", "geometry_msgs/msg/PoseStamped", typestore=store)
        for t, kind, p, q in sorted(rows, key=lambda r: (r[0], r[1])):
            if kind == "gt":
                msg = T["nav_msgs/msg/Odometry"](
                    header=header(t),
                    child_frame_id="body",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose(p, q), covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=zero, angular=zero), covariance=np.zeros(36)
                    ),
                )
                w.write(c_gt, t, store.serialize_ros1(msg, "nav_msgs/msg/Odometry"))
            else:
                msg = T["geometry_msgs/msg/PoseStamped"](header=header(t), pose=pose(p, q))
                w.write(c_est, t, store.serialize_ros1(msg, "geometry_msgs/msg/PoseStamped"))
    return path


def _evo_cli(tool: str, args: list[str], tmp_path: Path) -> dict[str, float]:
    """Run evo's own command (evo_ape / evo_rpe) and read the statistics it saves."""
    import shutil
    import subprocess
    import sys
    import zipfile

    exe = shutil.which(tool, path=str(Path(sys.executable).parent)) or shutil.which(tool)
    if exe is None:
        pytest.skip(f"{tool} is not installed")
    out = tmp_path / f"{tool}.zip"
    env = {**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"}
    subprocess.run(
        [exe, *args, "--save_results", str(out), "--no_warnings"],
        check=True,
        env=env,
        capture_output=True,
        timeout=300,
    )
    with zipfile.ZipFile(out) as z:
        return dict(json.loads(z.read("stats.json")))


def test_equals_evo_ape_and_evo_rpe_commands_on_a_bag(tmp_path: Path) -> None:
    t, T = _motion(400, 3)
    rng = np.random.default_rng(5)
    keep = np.sort(rng.choice(400, 300, replace=False))
    G = se3_from_rt(so3_exp(np.array([0.1, 0.0, -0.4])), np.array([0.5, 1.0, -0.2]))
    xi = np.concatenate([rng.normal(0, 0.01, (300, 3)), rng.normal(0, 0.03, (300, 3))], 1)
    est = Trajectory.from_matrices(
        t[keep] + rng.integers(-3_000_000, 3_000_000, 300), G @ T[keep] @ se3_exp(xi)
    )
    bag = _two_topic_bag(tmp_path / "run.bag", Trajectory.from_matrices(t, T), est)
    ape = _evo_cli("evo_ape", ["bag", str(bag), "/gt", "/est", "-a"], tmp_path)
    rpe = _evo_cli(
        "evo_rpe", ["bag", str(bag), "/gt", "/est", "-a", "--delta", "1", "--delta_unit", "m"], tmp_path
    )
    js = tmp_path / "r.json"
    assert (
        main(["evaluate", str(bag), str(bag), "--est-topic", "/est", "--ref-topic", "/gt", "--json", str(js)])
        == 0
    )
    d = json.loads(js.read_text())
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert d["ate"]["translation_m"][k] == pytest.approx(ape[k], abs=1e-9), k
        assert d["rpe"]["translation_m"][k] == pytest.approx(rpe[k], abs=1e-9), k
    assert 0.02 < ape["rmse"] < 0.1
