"""The run loop on a small synthetic EuRoC folder, with a stand-in estimator (see fakes.py)."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.errors import CalibrationError, ConfigError, DatasetError
from tagvio.estimator.types import State
from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.io.tagmap import read_tag_map
from tagvio.io.trajectory import read_trajectory
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.outputs import OUTPUT_FILES
from tagvio.pipeline.progress import ProgressInfo
from tagvio.pipeline.runner import run
from tagvio.pipeline.setup import prepare_run

from . import synthetic
from .fakes import FakeEstimator

N_FRAMES = 21  # 1 s at 20 Hz, both ends included


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("data") / "ds", drop_frames=(3, 4))


def _factory(made: list[FakeEstimator], **kw: Any) -> Any:
    def make(rig: Any, tag_map: Any, config: Any) -> FakeEstimator:
        est = FakeEstimator(rig, tag_map, config, **kw)
        made.append(est)
        return est

    return make


def test_complete_run_writes_every_file(dataset: Path, tmp_path: Path) -> None:
    made: list[FakeEstimator] = []
    cfg = RunConfig().with_overrides(batch_size=4)
    res = run(dataset, tmp_path / "out", cfg, estimator_factory=_factory(made))
    out = tmp_path / "out"
    assert {p.name for p in out.iterdir()} == set(OUTPUT_FILES)
    est = made[0]
    assert est.finished and len(est.frames) == N_FRAMES
    # stereo pairs with equal stamps form one frame; cam1 has no detections at frames 3 and 4
    assert [sorted(f.tags) for f in est.frames[2:6]] == [
        ["cam0", "cam1"],
        ["cam0"],
        ["cam0"],
        ["cam0", "cam1"],
    ]
    assert len(est.imu_t) == 201
    t_frames = [synthetic.T0_NS + k * synthetic.CAM_DT_NS for k in range(N_FRAMES)]
    smoothed = read_trajectory(out / "trajectory.tum")
    online = read_trajectory(out / "trajectory_online.tum")
    assert smoothed.t_ns.tolist() == t_frames and online.t_ns.tolist() == t_frames
    np.testing.assert_allclose(
        smoothed.matrices(), np.stack([synthetic.pose(t) for t in t_frames]), atol=1e-9
    )
    s = json.loads((out / "summary.json").read_text())
    assert res.summary == s
    assert s["status"] == "complete" and s["error"] is None
    assert (s["frames"], s["states"], s["online_states"], s["frames_with_state"]) == (21, 21, 21, 21)
    assert s["frame_status"] == {"ok": 21}
    assert s["tag_detections"] == {"cam0": "file", "cam1": "file"}
    assert s["cameras"] == ["cam0", "cam1"] and s["imu"] is True and s["mode"] == "tags"
    assert s["data_duration_s"] == pytest.approx(1.0) and s["run_duration_s"] == pytest.approx(1.0)
    assert s["real_time_factor"] > 0 and s["wall_time_s"] > 0
    assert s["ate"]["translation_m"]["rmse"] < 1e-9 and s["ate"]["matched"] == 21
    assert s["ate_online"]["translation_m"]["rmse"] < 1e-9
    assert s["estimator_counts"]["corners"] == 4 * (21 * 12 - 2 * 6)
    assert s["skips"]["skipped_no_tags"] == 0 and s["skips"]["images_unreadable"] == 0
    assert "corners" not in s["skips"]
    assert s["timing_ms"]["optimize"]["median"] == pytest.approx(0.2)
    assert s["config"]["estimator"]["batch_size"] == 4
    # the echo is the configuration that ran: the file's and options' plus the cameras the run used
    assert RunConfig.from_dict(s["config"]) == replace(cfg, cameras=("cam0", "cam1"))
    assert len(s["static_parameters"]["tags"]) == 6
    rows = list(csv.DictReader((out / "timing.csv").open()))
    assert len(rows) == 21 and all(float(r["total_ms"]) >= float(r["estimator_ms"]) for r in rows)
    cams = read_kalibr_camchain(out / "calibration.yaml")
    np.testing.assert_allclose(cams[1].T_b_c, synthetic.rig().camera("cam1").T_b_c, atol=1e-12)
    assert len(read_tag_map(out / "tags_estimated.yaml")) == 6


def test_interrupted_run_leaves_valid_files_for_what_it_finished(dataset: Path, tmp_path: Path) -> None:
    def interrupt(k: int) -> None:
        if k == 7:
            raise KeyboardInterrupt

    made: list[FakeEstimator] = []
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run(
            dataset,
            out,
            RunConfig().with_overrides(batch_size=3),
            estimator_factory=_factory(made, on_frame=interrupt),
        )
    assert made[0].finished  # the window was finished and written
    traj = read_trajectory(out / "trajectory.tum")
    assert len(traj) == 7
    assert len(read_trajectory(out / "trajectory_online.tum")) == 7
    assert len((out / "states.csv").read_text().splitlines()) == 1 + 7
    assert len(list(csv.DictReader((out / "timing.csv").open()))) == 7
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["frames"] == 7 and s["states"] == 7
    assert s["ate"]["matched"] == 7
    assert [c.name for c in read_kalibr_camchain(out / "calibration.yaml")] == ["cam0", "cam1"]


def test_failed_run_keeps_the_marginalized_states_and_says_why(dataset: Path, tmp_path: Path) -> None:
    def fail(k: int) -> None:
        if k == 7:
            raise RuntimeError("injected failure")

    made: list[FakeEstimator] = []
    out = tmp_path / "out"
    with pytest.raises(RuntimeError, match="injected failure"):
        run(
            dataset,
            out,
            RunConfig().with_overrides(batch_size=3),
            estimator_factory=_factory(made, on_frame=fail),
        )
    assert not made[0].finished
    assert len(read_trajectory(out / "trajectory.tum")) == 4  # frames 0..3 left the 3-state window
    assert len(read_trajectory(out / "trajectory_online.tum")) == 7
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "failed" and s["error"] == "RuntimeError: injected failure"


def test_summary_is_rewritten_during_the_run(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    seen: list[dict[str, Any]] = []

    def peek(k: int) -> None:
        if k == 11:
            seen.append(json.loads((out / "summary.json").read_text()))

    cfg = RunConfig.from_dict({"output": {"static_every_frames": 5}})
    run(dataset, out, cfg, estimator_factory=_factory([], on_frame=peek))
    assert seen[0]["status"] == "running" and seen[0]["frames"] == 10 and seen[0]["ate"] is None


def test_progress_is_reported_per_frame(dataset: Path, tmp_path: Path) -> None:
    infos: list[ProgressInfo] = []
    run(dataset, tmp_path / "out", progress=infos.append, estimator_factory=_factory([]))
    assert [i.frames for i in infos] == list(range(1, 22))
    assert infos[0].start_ns == synthetic.T0_NS and infos[-1].fraction == pytest.approx(1.0)


def test_one_camera_and_no_imu(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.5, with_imu=False, with_ground_truth=False)
    made: list[FakeEstimator] = []
    res = run(
        data, tmp_path / "out", RunConfig().with_overrides(cameras=["cam1"]), estimator_factory=_factory(made)
    )
    est = made[0]
    assert est.rig.imu is None and not est.config.use_imu
    assert len(est.frames) == 11 and all(list(f.tags) == ["cam1"] for f in est.frames)
    assert res.summary["imu"] is False and res.summary["ate"] is None and res.summary["cameras"] == ["cam1"]


def test_full_batch_uses_the_batch_solver(dataset: Path, tmp_path: Path) -> None:
    calls: list[Any] = []

    class Result:
        def __init__(self, states: list[State], static: Any) -> None:
            self.states, self.static = states, static

    def solver(rig: Any, tag_map: Any, imu: Any, frames: list[Any], config: Any) -> Result:
        calls.append((len(imu), len(frames)))
        states = [
            State(f.t_ns, synthetic.pose(f.t_ns), np.zeros(3), np.zeros(3), np.zeros(3)) for f in frames
        ]
        return Result(states, FakeEstimator(rig, tag_map, config).static_parameters())

    res = run(dataset, tmp_path / "out", RunConfig().with_overrides(full_batch=True), batch_solver=solver)
    assert calls == [(201, 21)]
    assert len(read_trajectory(tmp_path / "out" / "trajectory.tum")) == 21
    assert res.summary["full_batch"] is True and res.summary["batch_ms"] is not None
    assert res.summary["ate"]["translation_m"]["rmse"] < 1e-9


def test_bad_input_is_reported_before_anything_is_written(dataset: Path, tmp_path: Path) -> None:
    not_data = tmp_path / "notes.txt"
    not_data.write_text("hello")
    with pytest.raises(DatasetError, match="not a recording tagvio reads"):
        prepare_run(not_data, RunConfig())
    with pytest.raises(DatasetError, match="no such file or folder"):
        prepare_run(tmp_path / "missing", RunConfig())
    with pytest.raises(
        CalibrationError, match=r"camera 'cam2' has no calibration.*calibrated cameras: cam0, cam1"
    ):
        prepare_run(dataset, RunConfig().with_overrides(cameras=["cam0", "cam2"]))
    with pytest.raises(ConfigError, match="names camera 'cam1', which this run does not use"):
        prepare_run(
            dataset,
            RunConfig.from_dict({"cameras": ["cam0"], "estimator": {"estimate_extrinsics": ["cam1"]}}),
        )
    with pytest.raises(ConfigError, match=r"source.frame_time_camera names camera 'cam1', which this run "
                       r"does not use \(cameras: cam0\); name one of them, or leave it null"):
        prepare_run(
            dataset, RunConfig.from_dict({"cameras": ["cam0"], "source": {"frame_time_camera": "cam1"}})
        )
    with pytest.raises(DatasetError, match="camera 'cam0' has neither images nor tag detections"):
        prepare_run(dataset, RunConfig.from_dict({"frontend": {"detections": "images"}}))
    assert not (tmp_path / "out").exists()


def test_a_tag_map_is_required_when_tags_must_be_known(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.2, with_tag_map=False)
    with pytest.raises(ConfigError, match=r"no tag map .* and no estimator\.tag_size_m"):
        prepare_run(data, RunConfig())
    with pytest.raises(ConfigError, match="estimate_unknown_tags is false, so every tag must be known"):
        prepare_run(
            data, RunConfig.from_dict({"estimator": {"estimate_unknown_tags": False, "tag_size_m": 0.2}})
        )
    setup = prepare_run(data, RunConfig.from_dict({"estimator": {"tag_size_m": 0.2}}))
    assert setup.tag_map is None and setup.families == ("tag36h11",)
    tags = tmp_path / "tags.yaml"
    from tagvio.io.tagmap import write_tag_map

    write_tag_map(tags, synthetic.tag_map())
    setup = prepare_run(data, RunConfig().with_overrides(tag_map=tags))
    assert setup.tag_map is not None and len(setup.tag_map) == 6 and setup.tag_map_origin == str(tags)


def test_listed_images_keep_the_frames_without_recorded_detections(tmp_path: Path) -> None:
    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.5, blind_frames=(4, 5), with_images=True)
    made: list[FakeEstimator] = []
    res = run(data, tmp_path / "out", estimator_factory=_factory(made))
    est = made[0]
    assert len(est.frames) == 11  # the two frames without any detection still reach the estimator
    assert [f.n_tag_detections for f in est.frames[3:7]] == [12, 0, 0, 12]
    assert sorted(est.frames[4].tags) == ["cam0", "cam1"]
    assert res.summary["tag_detections"] == {"cam0": "file", "cam1": "file"}
    assert res.summary["skips"]["images_without_recorded_detections"] == 4
    assert res.summary["skips"]["skipped_no_tags"] == 2  # the fake skips them; the MHE uses the IMU


def test_an_earlier_runs_files_do_not_survive(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    for name in ("report.html", "map.ply", "trajectory.tum", "summary.json"):
        (out / name).write_text("from an earlier run")
    (out / "mine.txt").write_text("the user's")

    def fail(k: int) -> None:
        raise RuntimeError("at once")

    with pytest.raises(RuntimeError):
        run(dataset, out, estimator_factory=_factory([], on_frame=fail))
    assert not (out / "report.html").exists() and not (out / "map.ply").exists()
    for name in ("trajectory.tum", "trajectory_online.tum"):  # a header and no pose
        assert all(line.startswith("#") for line in (out / name).read_text().splitlines())
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    assert (out / "mine.txt").read_text() == "the user's"


def test_a_camchain_replaces_missing_sensor_yaml(tmp_path: Path) -> None:
    from tagvio.io.kalibr import write_kalibr_camchain

    data = synthetic.write_dataset(tmp_path / "ds", duration_s=0.2)
    (data / "mav0" / "cam1" / "sensor.yaml").unlink()
    with pytest.raises(
        CalibrationError, match=r"cam1/sensor\.yaml: file not found.*--calibration camchain\.yaml"
    ):
        prepare_run(data, RunConfig())
    camchain = tmp_path / "camchain.yaml"
    write_kalibr_camchain(camchain, synthetic.rig().cameras)
    setup = prepare_run(data, RunConfig().with_overrides(calibration=camchain))
    assert setup.cameras == ("cam0", "cam1") and setup.rig.imu is not None  # IMU from imu0/sensor.yaml
    np.testing.assert_allclose(
        setup.rig.camera("cam1").T_b_c, synthetic.rig().camera("cam1").T_b_c, atol=1e-12
    )


def test_nees_of_the_online_states(dataset: Path, tmp_path: Path) -> None:
    """States off the truth by known errors xi_k with a known covariance: NEES_k = sum (xi_k/sigma)^2."""
    rng = np.random.default_rng(7)
    sigma = np.array([0.01, 0.02, 0.01, 0.05, 0.03, 0.04])
    xis = rng.normal(size=(N_FRAMES, 6)) * sigma
    cfg = RunConfig.from_dict({"output": {"covariance": True}, "evaluation": {"align": "none"}})
    make = _factory([], pose_error=lambda k: xis[k], sigma6=sigma)
    res = run(dataset, tmp_path / "out", cfg, estimator_factory=make)
    nees = res.summary["nees_online"]
    assert nees["n"] == N_FRAMES
    assert nees["mean_pose_6dof"] == pytest.approx(np.sum((xis / sigma) ** 2, axis=1).mean(), rel=1e-6)
    rot = np.sum((xis[:, :3] / sigma[:3]) ** 2, axis=1).mean()
    assert nees["mean_rotation_3dof"] == pytest.approx(rot, rel=1e-6)
    lo, hi = nees["bounds95_mean_6dof"]
    assert lo < 6.0 < hi
    # without the option no covariance is asked for
    res2 = run(dataset, tmp_path / "out2", estimator_factory=_factory([], sigma6=sigma))
    assert res2.summary["nees_online"] is None


def test_real_time_factor_counts_the_data_up_to_the_last_frame(tmp_path: Path) -> None:
    """IMU recorded long after the last image (EuRoC excerpts keep the whole IMU) is read up to
    1 s after it (the rest is left out, with a note): the real-time factor is over the span up to
    the last frame."""
    data = synthetic.write_dataset(tmp_path / "ds", imu_beyond_s=4.0)
    s = run(data, tmp_path / "out", RunConfig(), estimator_factory=_factory([])).summary
    assert s["frames"] == N_FRAMES
    assert s["data_duration_s"] == pytest.approx(2.0) and s["run_duration_s"] == pytest.approx(1.0)
    assert [n.split(": ", 1)[1] for n in s["notes"] if "IMU samples" in n] == [
        "600 IMU samples later than 1 s after the last camera record are not read (nothing would use them)"
    ]
    assert s["real_time_factor"] == pytest.approx(1.0 / s["wall_time_s"])
    from tagvio.cli.run import format_summary

    assert "(1.00 s of data up to the last frame, 2.00 s read, " in format_summary(s)[0]
