"""The matching side in a process of its own (tagvio.pipeline.vo_process): bit-identical to the
sequential mode at feedback lag 0, deterministic and accurate at lag 1, errors of the child raised
in the caller with their message, no child left behind; and through ``tagvio run``."""

from __future__ import annotations

import functools
import json
import multiprocessing as mp
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import DatasetError, TagvioError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.frontend.tags import TagDetector
from tagvio.mapping.map import Map
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run
from tagvio.pipeline.vo import VisualMeasurer, drive, vo_estimator
from tagvio.pipeline.vo_process import MatchingProcess, drive_process
from tagvio.pipeline.vo_sides import ArrayFrames, DriveSpec
from tagvio.sim import generate, load_scenario

DURATION_S = 2.5
CFG = EstimatorConfig(pixel_sigma_px=0.3)


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    rec = generate(load_scenario("default"), seed=0, duration_s=DURATION_S)
    t = rec.frame_times_ns["cam0"]
    path = tmp_path_factory.mktemp("frames") / "cam0.npy"
    np.save(path, np.stack([rec.render("cam0", int(x)) for x in t.tolist()]))
    src = ArrayFrames(str(path), t, rec.imu.t_ns, rec.imu.gyro, rec.imu.accel)
    fams = tuple(sorted({x.family for x in rec.tag_map.tags}))
    return rec, src, functools.partial(TagDetector, families=fams, quad_decimate=2.0)


def _smoothed(out, final):  # type: ignore[no-untyped-def]
    T = {s.t_ns: s.T_w_b for d in out for s in d.result.marginalized}
    T.update({s.t_ns: s.T_w_b for s in final})
    ts = np.array(sorted(T))
    return ts, np.stack([T[t] for t in ts])


def _process_run(scene, lag):  # type: ignore[no-untyped-def]
    rec, src, det = scene
    spec = DriveSpec(src, rec.rig, ("cam0",), detector=det, tag_map=rec.tag_map)  # tags predicted
    with MatchingProcess(spec, lag=lag) as proc:
        est = vo_estimator(rec.rig, rec.tag_map, CFG, proc.mirror)
        out = list(drive_process(proc, est))
        ts, T = _smoothed(out, est.finish())
        final = proc.finish()
    assert not proc._proc.is_alive() and proc._proc.exitcode == 0
    return ts, T, final


def test_lag_zero_is_bit_identical_to_the_sequential_mode(scene) -> None:  # type: ignore[no-untyped-def]
    rec, src, det = scene
    m = Map()
    est = vo_estimator(rec.rig, rec.tag_map, CFG, m)
    out = list(drive(src(), est, VisualMeasurer(rec.rig, ["cam0"], m), "tags+vo", detector=det(),
                     tag_map=rec.tag_map))
    ts, T = _smoothed(out, est.finish())
    ts0, T0, final = _process_run(scene, lag=0)
    np.testing.assert_array_equal(ts0, ts)
    np.testing.assert_array_equal(T0, T)
    snap = m.snapshot()  # the map, the estimator's last writes included, comes back identical
    np.testing.assert_array_equal(final.snapshot.ids, snap.ids)
    np.testing.assert_array_equal(final.snapshot.p_w_l, snap.p_w_l)
    assert final.summary["map"]["removed_by_reason"] == dict(m.removal_counts)
    assert final.summary["map"]["by_state"]["tracked"] > 20  # landmarks refined by the estimator


def test_lag_one_is_deterministic_and_accurate(scene) -> None:  # type: ignore[no-untyped-def]
    rec = scene[0]
    ts1, T1, _ = _process_run(scene, lag=1)
    ts2, T2, final = _process_run(scene, lag=1)
    np.testing.assert_array_equal(ts1, ts2)
    np.testing.assert_array_equal(T1, T2)
    err = np.linalg.norm(T1[:, :3, 3] - np.stack([rec.pose_at(int(t))[:3, 3] for t in ts1]), axis=1)
    assert len(ts1) >= 40 and np.sqrt(np.mean(err**2)) < 0.0025  # measured 1.33 mm (lag 0: 1.33 mm)
    assert final.summary["map"]["by_state"]["tracked"] > 20


def test_tags_mode_in_a_process_equals_the_sequential_run(scene) -> None:  # type: ignore[no-untyped-def]
    """``tags``: no visual frontend and no feedback in the child; any lag gives the sequential
    run's result exactly (the child runs at most a few frames ahead)."""
    rec, src, det = scene
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
    ts, T = _smoothed(list(drive(src(), est, None, "tags", detector=det())), est.finish())
    with MatchingProcess(DriveSpec(src, rec.rig, ("cam0",), mode="tags", detector=det), lag=1) as proc:
        est = MovingHorizonEstimator(rec.rig, rec.tag_map, CFG)
        out = list(drive_process(proc, est, "tags"))
        ts1, T1 = _smoothed(out, est.finish())
        final = proc.finish()
    assert not proc._proc.is_alive() and proc._proc.exitcode == 0
    assert all(not d.measurements.points for d in out) and len(final.snapshot.ids) == 0
    np.testing.assert_array_equal(ts1, ts)
    np.testing.assert_array_equal(T1, T)
    assert len(ts) >= 40


def test_an_error_in_the_child_reaches_the_caller_and_the_child_is_gone(scene, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    rec, src, det = scene
    bad = tmp_path / "float.npy"
    np.save(bad, np.zeros((len(src.t_ns), 480, 752), dtype=np.float32))
    spec = DriveSpec(ArrayFrames(str(bad), src.t_ns, src.imu_t_ns, src.gyro, src.accel), rec.rig, ("cam0",),
                     detector=det)
    proc = MatchingProcess(spec, lag=1)
    est = vo_estimator(rec.rig, rec.tag_map, CFG, proc.mirror)
    msg = r"camera 'cam0' at t_ns=\d+ has dtype float32; give uint8"
    with pytest.raises(DatasetError, match=msg) as info:
        list(drive_process(proc, est))
    assert any("raised in the matching process" in n for n in getattr(info.value, "__notes__", []))
    assert not proc._proc.is_alive() and proc._proc.exitcode == 0
    assert not mp.active_children()


@pytest.fixture(scope="module")
def euroc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "rendered"
    simulate(load_scenario("default"), out, duration_s=2.5, seed=3, render=True, detections=False)
    return out


def _run(data: Path, out: Path, **frontend: object) -> dict:  # type: ignore[type-arg]
    cfg = RunConfig.from_dict({"mode": "tags+vo", "frontend": frontend, "evaluation": {"align": "none"},
                               "estimator": {"pixel_sigma_px": 0.3}})
    run(data, out, cfg)
    return json.loads((out / "summary.json").read_text())  # type: ignore[no-any-return]


def test_tagvio_run_in_a_matching_process(euroc: Path, tmp_path: Path) -> None:
    seq = _run(euroc, tmp_path / "seq", threaded=False)
    lag0 = _run(euroc, tmp_path / "lag0", feedback_lag=0)  # the default: a matching process
    lag1 = _run(euroc, tmp_path / "lag1")
    for name in ("trajectory.tum", "trajectory_online.tum", "states.csv", "map.ply"):
        assert (tmp_path / "lag0" / name).read_bytes() == (tmp_path / "seq" / name).read_bytes(), name
    for key in ("frames", "frames_with_state", "states", "frame_status", "data_start_ns", "data_end_ns",
                "skips", "estimator_counts", "map", "visual_frontend"):
        assert lag0[key] == seq[key], key
    assert lag0["map"]["points"] > 50 and lag0["visual_frontend"]["frame_status"]["ok"] > 30
    assert lag1["status"] == "complete" and lag1["frames"] == seq["frames"]
    assert lag1["data_duration_s"] == seq["data_duration_s"] > 2.4
    assert lag1["run_duration_s"] == seq["run_duration_s"] > 2.4
    assert lag1["ate"]["translation_m"]["rmse"] < 0.005
    # each side's CPU time (summary ``cpu_s``): in sequence one process does all the work
    assert seq["cpu_s"]["matching_process"] is None
    for s in (lag0, lag1):
        cpu = s["cpu_s"]
        assert 0.1 < cpu["matching_process"] < 2.0 * s["wall_time_s"]
        assert 0.1 < cpu["run"] < seq["cpu_s"]["run"]  # the frontend's work is the child's
    assert not mp.active_children()


def test_a_matching_process_started_ahead_gives_the_same_run(euroc: Path, tmp_path: Path) -> None:
    """``tagvio run`` starts the matching process before it imports the estimator
    (tagvio.pipeline.child): the run takes it over; the files are those of a run that started its
    own, and the child is gone after the run."""
    from tagvio.pipeline.child import StartedChild

    cfg = RunConfig.from_dict({"mode": "tags+vo", "evaluation": {"align": "none"},
                               "estimator": {"pixel_sigma_px": 0.3}, "frontend": {"feedback_lag": 0}})
    child = StartedChild()
    run(euroc, tmp_path / "ahead", cfg, matching_child=child)
    assert child.taken and not child.process.is_alive() and child.process.exitcode == 0
    run(euroc, tmp_path / "own", cfg)
    for name in ("trajectory.tum", "states.csv", "map.ply"):
        assert (tmp_path / "ahead" / name).read_bytes() == (tmp_path / "own" / name).read_bytes(), name
    assert not mp.active_children()


@pytest.mark.parametrize("case", ["bad input", "refused config", "sequential"])
def test_a_matching_process_started_ahead_is_stopped_when_the_run_does_not_take_it(
    euroc: Path, tmp_path: Path, case: str
) -> None:
    from tagvio.pipeline.child import StartedChild

    child = StartedChild()
    if case == "bad input":
        with pytest.raises(DatasetError, match="missing: no such file or folder"):
            run(tmp_path / "missing", tmp_path / "out", RunConfig.from_dict({"mode": "tags+vo"}),
                matching_child=child)
    elif case == "refused config":
        with pytest.raises(TagvioError, match="--full-batch runs tags only"):
            run(euroc, tmp_path / "out", RunConfig.from_dict({"mode": "tags+vo", "full_batch": True}),
                matching_child=child)
    else:  # a run that measures in this process needs no child
        cfg = RunConfig.from_dict({"mode": "tags+vo", "frontend": {"threaded": False}})
        assert run(euroc, tmp_path / "out", cfg, matching_child=child).summary["status"] == "complete"
    assert child.taken and not child.process.is_alive()
    with pytest.raises(RuntimeError, match="taken or closed already"):
        child.take()
    assert not mp.active_children()


@pytest.mark.parametrize("lag", [1, None])
def test_finish_early_returns_the_childs_map_mid_stream(scene, lag) -> None:  # type: ignore[no-untyped-def]
    """A run stopped before the stream's end (SIGINT, SIGTERM) still gets the map: the child takes
    the estimator's last writes, sends its map as it is and exits normally."""
    rec, src, det = scene
    spec = DriveSpec(src, rec.rig, ("cam0",), detector=det, tag_map=rec.tag_map)
    with MatchingProcess(spec, lag=lag) as proc:
        est = vo_estimator(rec.rig, rec.tag_map, CFG, proc.mirror)
        frames = drive_process(proc, est)  # held: closing the stream would stop the child
        for k, _ in enumerate(frames):
            if k == 30:  # 1.5 s of 2.5 s
                break
        est.finish()
        assert not proc.ended
        final = proc.finish_early(timeout_s=30.0)
    assert final is not None and final.summary["map"]["points"] > 20
    assert len(final.snapshot.ids) == final.summary["map"]["points"]
    assert not proc._proc.is_alive() and proc._proc.exitcode == 0
    assert proc.finish_early() is final  # idempotent once it has the map
    frames.close()
