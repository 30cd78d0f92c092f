"""``tagvio run`` end to end: a simulated recording through the real estimator, and bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from tagvio.cli.main import main
from tagvio.geometry.lie import se3_exp, se3_inv, so3_log
from tagvio.io.euroc import EurocDataset
from tagvio.io.kalibr import read_kalibr_camchain, write_kalibr_camchain
from tagvio.io.tagmap import read_tag_map
from tagvio.io.trajectory import read_trajectory


@pytest.fixture(scope="module")
def sim5(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 s of the default scenario: IMU, ground truth, tag map and the simulator's detections."""
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "default5"
    simulate(load_scenario("default"), out, duration_s=5.0, seed=3, render=False)
    return out


def test_run_on_a_simulated_recording(sim5: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert main(["run", str(sim5), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert (
        "ATE (smoothed):" in printed
        and "x real time" in printed
        and "tag detections: cam0 recorded" in printed
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["input"] == str(sim5.resolve())
    # the ground-truth file is named (absolute) for `tagvio report`
    gt = Path(s["ground_truth"])
    assert gt.is_absolute() and gt == (sim5 / "mav0" / "state_groundtruth_estimate0" / "data.csv").resolve()
    assert s["frames"] == 101  # 5 s at 20 Hz, both ends
    assert s["states"] >= 90 and s["frame_status"].get("ok", 0) >= 90
    # the simulator's detections have 0.3 px noise: the estimate is within millimetres of the truth
    assert s["ate"]["translation_m"]["rmse"] < 0.01
    assert s["ate"]["rotation_deg"]["rmse"] < 0.5
    assert s["ate_online"]["translation_m"]["rmse"] < 0.02
    assert s["real_time_factor"] > 0
    assert 0 < s["reprojection_rms_px"] < 1.0
    traj = read_trajectory(out / "trajectory.tum")
    assert len(traj) == s["states"] and np.all(np.diff(traj.t_ns) > 0)
    assert len(read_trajectory(out / "trajectory_online.tum")) == s["online_states"]
    assert len((out / "states.csv").read_text().splitlines()) == 1 + s["states"]
    assert len((out / "timing.csv").read_text().splitlines()) == 1 + s["frames"]
    cams = read_kalibr_camchain(out / "calibration.yaml")
    # extrinsics were held fixed: calibration.yaml holds the input's T_b_c
    np.testing.assert_allclose(cams[0].T_b_c, EurocDataset.open(sim5).rig.camera("cam0").T_b_c, atol=1e-12)
    assert len(read_tag_map(out / "tags_estimated.yaml")) == len(read_tag_map(sim5 / "tags.yaml"))


def test_run_with_overrides_full_batch(sim5: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "run.yaml"
    cfg.write_text("estimator:\n  max_iterations: 3\nevaluation:\n  align: posyaw\n")
    out = tmp_path / "batch"
    assert (
        main(
            [
                "run",
                str(sim5),
                "--out",
                str(out),
                "--config",
                str(cfg),
                "--full-batch",
                "--batch-size",
                "4",
                "--set",
                "estimator.max_iterations=2",
                "--set",
                "estimator.estimate_extrinsics=all",
                "--quiet",
            ]
        )
        == 0
    )
    s = json.loads((out / "summary.json").read_text())
    assert s["full_batch"] is True and s["config"]["estimator"]["batch_size"] == 4
    # --set wins over the file; the echo is the configuration that ran ("all" resolved to the cameras)
    assert s["config"]["estimator"]["max_iterations"] == 2 and s["config_file"] == str(cfg)
    assert s["config"]["cameras"] == s["cameras"]
    assert s["config"]["estimator"]["estimate_extrinsics"] == s["cameras"]
    assert s["static_parameters"]["extrinsics_estimated"] == sorted(s["cameras"])
    # the robust first stage iterated; here no corner is beyond huber_k sigmas, so the second
    # stage's least-squares cost is the first's and it may start at its minimum (0 iterations)
    assert s["batch"]["stage1_iterations"] >= 1 and s["batch"]["converged"] is True
    assert s["ate"]["align"] == "posyaw"
    assert s["ate"]["translation_m"]["rmse"] < 0.01
    assert s["online_states"] == 0 and s["states"] >= 90


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--mode", "slam"], "mode 'slam' is not available in this version; accepted modes: tags, "
                             "tags+vo, vo"),
        (["--mode", "TAGS"], "accepted modes: tags, tags+vo, vo"),
        (["--cameras", "cam0,cam3"], "camera 'cam3' has no calibration"),
        (["--batch-size", "1"], "batch_size must be an integer in 2..50"),
        (["--topics", "imu"], "--topics: 'imu' is not KEY=TOPIC"),
        (["--set", "estimator.batchsize=4"],
         "--set estimator.batchsize=4: unknown key 'estimator.batchsize'; "
         "did you mean 'estimator.batch_size'?"),
        (["--set", "frontend.visual.klt.levels=9"],
         "--set frontend.visual.klt.levels=9: 'frontend.visual.klt.levels' = 9 must be at most 8"),
        (["--set", "frontend.matching=fork"],
         "--set frontend.matching=fork: 'frontend.matching' = 'fork' is not one of: process, thread"),
        (["--set", "estimator.batch_size"], "--set: 'estimator.batch_size' is not KEY=VALUE"),
    ],
)
def test_bad_options_are_clear_errors(
    sim5: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    assert main(["run", str(sim5), "--out", str(tmp_path / "o"), *extra]) == 1
    err = capsys.readouterr().err
    assert err.startswith("tagvio run: error: ") and message in err
    assert not (tmp_path / "o").exists()


def test_bad_paths_and_config_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path / "nothing"), "--out", str(tmp_path / "o")]) == 1
    assert "no such file or folder" in capsys.readouterr().err
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert main(["run", str(f), "--out", str(tmp_path / "o")]) == 1
    assert "not a recording tagvio reads" in capsys.readouterr().err
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("frontend:\n  familes: [tag36h11]\n")
    assert main(["run", str(tmp_path), "--config", str(cfg), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert f"{cfg}: unknown key 'frontend.familes'; did you mean 'frontend.families'?" in err


def test_help_lists_the_options(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = capsys.readouterr().out
    for opt in (
        "--config",
        "--tag-map",
        "--mode",
        "--cameras",
        "--batch-size",
        "--estimate-extrinsics",
        "--full-batch",
        "--calibration",
        "--imu-calibration",
        "--topics",
        "--out",
    ):
        assert opt in text


def test_calibration_override_and_estimated_extrinsics(sim5: Path, tmp_path: Path) -> None:
    """--calibration replaces sensor.yaml; --estimate-extrinsics pulls a camchain that is 2 cm and
    2 degrees off back toward the truth, and calibration.yaml carries the estimate."""
    truth = EurocDataset.open(sim5).rig.camera("cam0")
    off = se3_exp(np.r_[np.full(3, np.radians(2.0) / np.sqrt(3)), np.full(3, 0.02 / np.sqrt(3))])
    camchain = tmp_path / "camchain.yaml"
    write_kalibr_camchain(camchain, [replace(truth, T_b_c=truth.T_b_c @ off)])
    out = tmp_path / "ext"
    argv = ["run", str(sim5), "--out", str(out), "--calibration", str(camchain), "--estimate-extrinsics"]
    assert main([*argv, "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["static_parameters"]["extrinsics_estimated"] == ["cam0"]
    est = read_kalibr_camchain(out / "calibration.yaml")[0].T_b_c
    np.testing.assert_allclose(est, np.array(s["static_parameters"]["T_b_c"]["cam0"]), atol=1e-12)
    err = se3_inv(truth.T_b_c) @ est
    assert np.linalg.norm(err[:3, 3]) < 0.01  # from 20 mm
    assert np.degrees(np.linalg.norm(so3_log(err[:3, :3]))) < 0.3  # from 2 deg


def test_run_on_a_bag_with_explicit_topics(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    bag = simulate(
        load_scenario("default"), tmp_path / "rec.bag", fmt="rosbag1", duration_s=2.0, render=False
    )
    out = tmp_path / "run"
    argv = [
        "run",
        str(bag),
        "--out",
        str(out),
        "--topics",
        "imu=/imu0",
        "cam0.tags=/cam0/tags",
        "ground_truth=/ground_truth",
    ]
    assert main(argv) == 0
    assert "tag detections: cam0 recorded; IMU: yes" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "complete" and s["frames"] == 41 and s["imu"] is True
    assert s["ate"]["translation_m"]["rmse"] < 0.01
    # a wrong topic is named in the error
    assert main(["run", str(bag), "--out", str(tmp_path / "o2"), "--topics", "imu=/imu9"]) == 1
    assert "/imu9" in capsys.readouterr().err


def test_ctrl_c_keeps_valid_outputs(
    sim5: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    from tagvio.pipeline.progress import ProgressBar, ProgressInfo

    def interrupt_at_40(self: ProgressBar, info: ProgressInfo) -> None:
        if info.frames == 40:
            raise KeyboardInterrupt

    monkeypatch.setattr(ProgressBar, "__call__", interrupt_at_40)
    out = tmp_path / "run"
    assert main(["run", str(sim5), "--out", str(out)]) == 130
    assert "interrupted; outputs written so far are kept" in capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["frames"] == 40
    # the states of the 40 frames (the first few initialize): those that left the window and the
    # window, finished after the interruption
    traj = read_trajectory(out / "trajectory.tum")
    assert len(traj) == s["states"] >= 30
    # online: every state but those of the frames before the start (solved once it started)
    pre = s["estimator_counts"].get("prestart_states", 0)
    assert len(read_trajectory(out / "trajectory_online.tum")) == s["online_states"] == s["states"] - pre
    assert s["ate"]["translation_m"]["rmse"] < 0.01
    assert len(read_kalibr_camchain(out / "calibration.yaml")) == 1


def test_vo_mode_on_the_simulators_default_output(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``tagvio simulate``'s default output (images and tag_detections.csv) through ``--mode tags+vo``:
    the recorded tags and the images' features both reach the estimator; map.ply is listed."""
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    data = tmp_path / "sim"
    simulate(load_scenario("default"), data, duration_s=2.0, seed=3, render=True)
    out = tmp_path / "vo"
    assert main(["run", str(data), "--mode", "tags+vo", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tag detections: cam0 recorded; IMU: yes" in text
    assert text.rstrip().endswith("timing.csv, summary.json, map.ply")
    s = json.loads((out / "summary.json").read_text())
    assert s["map"]["points"] > 50 and s["estimator_counts"]["vo_observations"] > 200  # 197 and 471 measured


@pytest.mark.parametrize(
    ("cpu", "wall", "expected"),
    [
        (None, 10.0, None),
        ({"run": 4.0, "matching_process": None}, 10.0, "CPU: 4.0 s in 10.0 s wall time"),
        ({"run": 6.0, "matching_process": 9.5}, 10.0,
         "CPU: estimator process 6.0 s, matching process 9.5 s in 10.0 s wall time; the matching process "
         "(images, tag detection, features) bounds the speed: recorded tag detections, or "
         "frontend.quad_decimate 2 (small tags lost), lighten it"),
        ({"run": 9.2, "matching_process": 7.0}, 10.0,
         "CPU: estimator process 9.2 s, matching process 7.0 s in 10.0 s wall time; the estimator bounds "
         "the speed"),
        ({"run": 6.0, "matching_process": 7.0}, 10.0,
         "CPU: estimator process 6.0 s, matching process 7.0 s in 10.0 s wall time"),
    ],
)
def test_the_cpu_line_names_the_side_that_bounds_the_speed(
    cpu: object, wall: float, expected: str | None
) -> None:
    from tagvio.cli.run import _fmt_cpu

    assert _fmt_cpu(cpu, wall) == expected
