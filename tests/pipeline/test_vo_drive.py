"""Visual odometry end to end on the simulator's rendered images (tagvio.pipeline.vo.drive):
tags vs tags+vo vs vo, deterministic and threaded modes, bad input, map point refinement."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace

import numpy as np
import pytest

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.frontend.tags import TagDetector
from tagvio.io.records import ImuSample, TagDetectionsMessage
from tagvio.mapping.map import Map
from tagvio.mapping.truth import refinement_errors, truth_by_ray
from tagvio.pipeline.vo import CameraFrame, VisualMeasurer, drive, vo_estimator
from tagvio.sim import generate, load_scenario

DURATION_S = 5.0
CAM = "cam0"


@pytest.fixture(scope="module")
def data():  # type: ignore[no-untyped-def]
    rec = generate(load_scenario("default"), seed=0, duration_s=DURATION_S)
    det = TagDetector(families=tuple(sorted({t.family for t in rec.tag_map.tags})))
    frames = []
    for t in rec.frame_times_ns[CAM].tolist():
        img = rec.render(CAM, int(t))
        frames.append((int(t), img, det.detect(img, int(t), CAM)))
    return rec, frames


def _items(rec, frames, tags_until_s: float | None = None, images=None) -> Iterator[ImuSample | CameraFrame]:  # type: ignore[no-untyped-def]
    imu = rec.imu
    j = 0
    t_first = frames[0][0]
    for k, (t, img, tags) in enumerate(frames):
        while j < len(imu.t_ns) and imu.t_ns[j] <= t:
            yield ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j])
            j += 1
        if tags_until_s is not None and (t - t_first) * 1e-9 >= tags_until_s:
            tags = TagDetectionsMessage(t, CAM, ())
        yield CameraFrame(t, {CAM: img if images is None else images[k]}, {CAM: tags})


def _run(data, mode: str, *, threaded: bool = False, tags_until_s: float | None = None, images=None):  # type: ignore[no-untyped-def]
    rec, frames = data
    cfg = EstimatorConfig(pixel_sigma_px=0.3)
    m = Map(max_retired=100_000)  # removed points too (the refinement statistics)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg) if mode == "tags" else vo_estimator(
        rec.rig, rec.tag_map, cfg, m)
    meas = None if mode == "tags" else VisualMeasurer(rec.rig, [CAM], m)
    out = list(drive(_items(rec, frames, tags_until_s, images), est, meas, mode, threaded=threaded))
    smoothed = {}
    for d in out:
        for s in d.result.marginalized:
            smoothed[s.t_ns] = s.T_w_b
    for s in est.finish():
        smoothed[s.t_ns] = s.T_w_b
    ts = np.array(sorted(smoothed))
    P = np.stack([smoothed[t][:3, 3] for t in ts])
    P_true = np.stack([rec.pose_at(int(t))[:3, 3] for t in ts])
    return est, m, meas, out, ts, P, P_true


def test_deterministic_mode_is_identical_run_after_run(data) -> None:  # type: ignore[no-untyped-def]
    _, m1, _, _, ts1, P1, _ = _run(data, "tags+vo")
    _, m2, _, _, ts2, P2, _ = _run(data, "tags+vo")
    np.testing.assert_array_equal(ts1, ts2)
    np.testing.assert_array_equal(P1, P2)
    s1, s2 = m1.snapshot(), m2.snapshot()
    np.testing.assert_array_equal(s1.ids, s2.ids)
    np.testing.assert_array_equal(s1.p_w_l, s2.p_w_l)


def test_tags_plus_vo_keeps_tracking_where_tags_drift_on_imu(data) -> None:  # type: ignore[no-untyped-def]
    """Tags only for the first 2 s, in both modes: tags drifts on the IMU alone (measured 21.6 mm
    at 5 s), tags+vo keeps tracking (measured under 2.5 mm throughout)."""
    cut = 2.0
    _, _, _, _, ts, P_t, P_true = _run(data, "tags", tags_until_s=cut)
    est, m, meas, _, ts_v, P_v, P_true_v = _run(data, "tags+vo", tags_until_s=cut)
    np.testing.assert_array_equal(ts, ts_v)
    after = (ts - ts[0]) * 1e-9 >= cut
    e_tags = np.linalg.norm(P_t - P_true, axis=1)[after]
    e_vo = np.linalg.norm(P_v - P_true_v, axis=1)[after]
    assert np.max(e_vo) < 0.005, np.max(e_vo)
    assert np.max(e_tags) > 3.0 * np.max(e_vo), (np.max(e_tags), np.max(e_vo))
    assert est.counts["reinitializations"] == 0
    # the map: tracked points written back by the estimator, removals counted by reason
    assert m.state_counts()["tracked"] > 50
    assert set(m.removal_counts) >= {"lost", "outlier", "left_window"}
    assert meas is not None and meas.status_counts.get("ok", 0) > 90


def test_vo_after_a_tag_start_keeps_drift_under_2_percent(data) -> None:  # type: ignore[no-untyped-def]
    """vo: tags for the initial pose only, then map points and the IMU (measured 1.6 %)."""
    est, _, _, _, _, P, P_true = _run(data, "vo")
    e = np.linalg.norm(P - P_true, axis=1)
    dist = float(np.sum(np.linalg.norm(np.diff(P_true, axis=0), axis=1)))
    assert dist > 1.0
    assert est.counts["reinitializations"] == 0
    assert est.counts["vo_observations"] > 3000
    assert np.max(e) < 0.02 * dist, (np.max(e), dist)


def test_tags_plus_vo_better_than_tags() -> None:
    """10 s (the map points' information accumulates over their tracks under the default
    ``condition`` policy: on 5 s, mostly the start-up settling, tags+vo is 9 % above tags; on 10 s
    5.6 % below, on 30 s 15 % below, docs/vo.md)."""
    rec = generate(load_scenario("default"), seed=0, duration_s=10.0)
    det = TagDetector(families=tuple(sorted({t.family for t in rec.tag_map.tags})))
    frames = []
    for t in rec.frame_times_ns[CAM].tolist():
        img = rec.render(CAM, int(t))
        frames.append((int(t), img, det.detect(img, int(t), CAM)))
    _, _, _, _, _, P_t, P_true = _run((rec, frames), "tags")
    _, _, _, _, _, P_v, P_true_v = _run((rec, frames), "tags+vo")
    ate_t = np.sqrt(np.mean(np.sum((P_t - P_true) ** 2, axis=1)))
    ate_v = np.sqrt(np.mean(np.sum((P_v - P_true_v) ** 2, axis=1)))
    assert ate_v < 0.98 * ate_t, (ate_v, ate_t)  # measured 0.845 vs 0.895 mm


def test_threaded_mode_runs_the_same_steps(data) -> None:  # type: ignore[no-untyped-def]
    est, _, _, out, _, P, P_true = _run(data, "tags+vo", threaded=True)
    _, frames = data
    assert len(out) == len(frames)
    assert sum(d.result.state is not None for d in out) >= len(frames) - 6
    assert np.sqrt(np.mean(np.sum((P - P_true) ** 2, axis=1))) < 0.003
    assert est.counts["vo_observations"] > 3000


def test_bad_frames_are_reported_and_vo_recovers(data) -> None:  # type: ignore[no-untyped-def]
    """Black, saturated, frozen, textureless frames and a sudden jump in vo mode: the frontend
    says what happened, the estimator keeps a state at every frame (IMU), and the map point
    observations resume after the bad stretch."""
    _, frames = data
    images = [img for _, img, _ in frames]
    rng = np.random.default_rng(0)
    images[40] = np.zeros_like(images[40])
    images[41] = np.full_like(images[41], 255)
    images[42] = images[39]
    images[43] = images[39]  # frozen: the same buffer again
    images[44] = (128 + rng.normal(0, 0.5, images[44].shape)).clip(0, 255).astype(np.uint8)
    images[60] = images[85]  # a sudden jump (a frame from elsewhere)
    est, _, meas, out, _, P, P_true = _run(data, "vo", images=images)
    assert meas is not None
    st = meas.status_counts
    assert st.get("black_frame") == 1 and st.get("saturated_frame") == 1
    assert st.get("frozen_frame", 0) >= 1 and st.get("no_texture", 0) >= 1
    assert st.get("tracking_lost", 0) >= 1
    assert all(d.result.state is not None for d in out[5:])
    assert est.counts["reinitializations"] == 0
    late = [d for d in out[70:] if d.measurements.points]
    assert late and all(int(np.sum(d.measurements.points[CAM].has_position)) > 20 for d in late)
    e = np.linalg.norm(P - P_true, axis=1)
    assert np.max(e) < 0.05, np.max(e)


def test_map_points_against_the_rendered_scene(data) -> None:  # type: ignore[no-untyped-def]
    """Each map point's truth: its first observation ray (true pose) cast into the scene. With
    tags+vo the refined points lie within a few centimetres of it (measured median 2.9 cm at
    ~2 m depth; the KLT tracks themselves slide 0.4-4.7 cm over 64 frames on this texture,
    which bounds the refinement; on exact observations see tests/estimator/test_vo_landmarks)."""
    rec, _ = data
    _, m, _, _, _, _, _ = _run(data, "tags+vo")
    cal = rec.rig.cameras[0]
    pts = [p for p in (*m.points(), *m.retired()) if p.has_position]
    truth = truth_by_ray(pts, cal.camera, lambda t: rec.pose_at(int(t)) @ np.asarray(cal.T_b_c),
                         rec.world.intersect)
    assert len(truth) > 0.95 * len(pts) > 100
    ref = refinement_errors(pts, truth)
    assert ref.n_points == len(truth)
    assert np.median(ref.final_err_m) < 0.05, np.median(ref.final_err_m)
    rows = ref.median_by_obs((2, 5, 10, 20))
    assert [r[0] for r in rows] == ["2-4", "5-9", "10-19", ">=20"]
    assert all(np.isfinite(r[2]) and r[2] < 0.06 for r in rows), rows


def test_config_replace_keeps_vo_options() -> None:
    cfg = replace(EstimatorConfig(), vo_marginalization="marginalize")
    assert cfg.vo_marginalization == "marginalize"
