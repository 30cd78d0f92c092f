"""Stereo in the map point model: candidates triangulated from one stereo frame
(tagvio.estimator.stereo_init) and both cameras' observations of a point at one state as factors
(tagvio.estimator.landmarks), on exact synthetic observations of the simulator's true landmarks
seen by its EuRoC stereo pair (no rendering: fast)."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.landmarks import MapPointModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.stereo_init import triangulate_stereo
from tagvio.estimator.types import FrameMeasurements
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.sim import generate, load_scenario

from ._helpers import finished_position_errors

DURATION_S = 2.0
CAMS = ("cam0", "cam1")


@pytest.fixture(scope="module")
def rec():  # type: ignore[no-untyped-def]
    return generate(load_scenario("stereo"), seed=0, duration_s=DURATION_S)


def _cal(rec, name: str):  # type: ignore[no-untyped-def]
    return next(c for c in rec.rig.cameras if c.name == name)


def _observe(rec, cam: str, T_w_b: np.ndarray, p_w: np.ndarray, rng: np.random.Generator, sigma: float):  # type: ignore[no-untyped-def]
    """Visible mask, pixels (noise ``sigma``) and normalized coordinates of ``p_w`` in ``cam``."""
    cal = _cal(rec, cam)
    T_w_c = T_w_b @ np.asarray(cal.T_b_c)
    p_c = (np.linalg.inv(T_w_c) @ np.c_[p_w, np.ones(len(p_w))].T).T[:, :3]
    uv, valid = cal.camera.project(p_c)
    ok = valid & (p_c[:, 2] > 0.3) & cal.camera.in_image(uv, margin=20.0)
    uv = uv + rng.normal(0.0, sigma, uv.shape)
    xn = np.full_like(uv, np.nan)
    xn[ok] = cal.camera.undistort(uv[ok])
    return ok, uv, xn


def _result(t: int, cam: str, ids: np.ndarray, uv: np.ndarray, xn: np.ndarray,
            has: np.ndarray) -> FrontendResult:
    return FrontendResult(t, cam, ids, uv, xn, has, np.zeros(0, np.int64), False, "none", "ok", {}, {})


def _visible_in_both(rec, t: int, rng: np.random.Generator) -> np.ndarray:  # type: ignore[no-untyped-def]
    T = rec.pose_at(t)
    both = np.ones(len(rec.landmarks_w), dtype=bool)
    for cam in CAMS:
        both &= _observe(rec, cam, T, rec.landmarks_w, rng, 0.0)[0]
    return np.flatnonzero(both)


def test_one_stereo_frame_triangulates_the_points(rec) -> None:  # type: ignore[no-untyped-def]
    """Candidates seen by both cameras at one state, at the true pose: exact pixels give the
    true points (< 0.1 mm); 0.2 px noise gives them within the stereo depth error
    sigma_z = z^2 / (f b) * 0.2 px * sqrt(2) (RMS within 2.5 sigma_z, each within 8 sigma_z:
    EuRoC's strong barrel distortion, k1 = -0.28, magnifies pixel noise away from the centre;
    measured RMS 1.9 sigma_z, largest 5.3 sigma_z); a point 40 m away (0.16 deg of parallax over the
    11 cm baseline) is rejected, as is a candidate one camera alone sees."""
    rng = np.random.default_rng(1)
    t = int(rec.frame_times_ns["cam0"][10])
    T = rec.pose_at(t)
    lm = _visible_in_both(rec, t, rng)[:60]
    assert lm.size == 60
    cal0 = _cal(rec, "cam0")
    T_w_c0 = T @ np.asarray(cal0.T_b_c)
    far = T_w_c0[:3, :3] @ np.array([0.3, 0.2, 40.0]) + T_w_c0[:3, 3]
    p_w = np.r_[rec.landmarks_w[lm], far[None]]
    ids = np.arange(100, 100 + p_w.shape[0], dtype=np.int64)
    statics = StaticRegistry(rec.rig, rec.tag_map, EstimatorConfig())
    for sigma in (0.0, 0.2):
        pts = {}
        for cam in CAMS:
            ok, uv, xn = _observe(rec, cam, T, p_w, rng, sigma)
            assert ok.all()
            pts[cam] = _result(t, cam, ids, uv, xn, np.zeros(ids.size, dtype=bool))
        # a candidate only cam1 sees (another id): one view, no triangulation
        lone = np.array([7], dtype=np.int64)
        r1 = pts["cam1"]
        pts["cam1"] = _result(t, "cam1", np.r_[r1.point_ids, lone], np.r_[r1.uv, r1.uv[:1]],
                              np.r_[r1.xn, r1.xn[:1]], np.zeros(ids.size + 1, dtype=bool))
        counts: Counter[str] = Counter()
        got_ids, got_p, err = triangulate_stereo(FrameMeasurements(t, {}, pts), T, statics, 1.0, counts)
        np.testing.assert_array_equal(got_ids, ids[:-1])  # all but the far one (and the lone one)
        assert counts == Counter(vo_stereo_triangulated=60, vo_stereo_rejected=1)
        z = (np.linalg.inv(T_w_c0) @ np.c_[p_w[:-1], np.ones(60)].T)[2]
        e = np.linalg.norm(got_p - p_w[:-1], axis=1)
        if sigma == 0.0:
            assert np.all(e < 1e-4), e.max()
        else:
            s_z = z**2 / (458.0 * 0.11) * sigma * np.sqrt(2.0)
            assert np.sqrt(np.mean(e**2)) < 2.5 * np.sqrt(np.mean(s_z**2)), (e, s_z)
            assert np.all(e < 8.0 * s_z), np.max(e / s_z)
        assert np.all(err <= 2.0)


def _run(rec, cams: tuple[str, ...], tags_until_s: float, seed: int = 0):  # type: ignore[no-untyped-def]
    """The MHE with exact-but-noisy (0.3 px) observations of 150 true landmarks in ``cams``, that
    start as candidates (no position); tags until ``tags_until_s``."""
    rng = np.random.default_rng(seed)
    times = rec.frame_times_ns["cam0"]
    t_first = int(times[0])
    lm = _visible_in_both(rec, int(times[len(times) // 2]), rng)
    lm = lm[rng.permutation(lm.size)[:150]]
    m = Map()
    map_ids = m.add_candidates(t_first, "cam0", np.zeros((lm.size, 2)))
    config = EstimatorConfig()
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, config)
    est.add_model(MapPointModel(m, config))
    dets = {int(d.t_ns): d for d in rec.tag_detections["cam0"]}
    imu = rec.imu
    j = 0
    states = {}
    per_frame = []  # (observations of the frame in both cameras, model counts after it)
    for t in times.tolist():
        while j < len(imu.t_ns) and imu.t_ns[j] <= t:
            est.add_imu(ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j]))
            j += 1
        T = rec.pose_at(t)
        pts = {}
        for cam in cams:
            ok, uv, xn = _observe(rec, cam, T, rec.landmarks_w[lm], rng, 0.3)
            ids = map_ids[ok]
            m.add_observations(ids, t, cam, uv[ok])
            _, has = m.positions(ids)
            pts[cam] = _result(t, cam, ids, uv[ok], xn[ok], has)
        tags = {"cam0": dets[t]} if t in dets and (t - t_first) * 1e-9 < tags_until_s else {}
        r = est.add_frame(FrameMeasurements(t, tags, pts))
        per_frame.append((pts, Counter(est.counts)))
        for s in r.marginalized:
            states[s.t_ns] = s.T_w_b
    err = finished_position_errors(est, states, rec.pose_at)
    return est, m, map_ids, lm, err, per_frame


def test_both_views_enter_at_one_state_and_start_points_without_motion(rec) -> None:  # type: ignore[no-untyped-def]
    """Points that start as candidates: with cam0 and cam1 each becomes a variable at the first
    state that sees it (two observations of that one state, triangulated from the pair), every
    later state adds both cameras' observations, the points converge on the truth and the
    trajectory holds after the tags stop at 0.5 s (measured over 3 s: 1.06 mm ATE; cam0 alone
    on the same points given their positions 10 cm off: 0.82 mm, the points being there from
    the first frame)."""
    est, m, map_ids, lm, err, per_frame = _run(rec, CAMS, tags_until_s=0.5)
    c = est.counts
    assert c["reinitializations"] == 0
    # the first frame that makes variables: both cameras' observations of each, one state
    k = next(i for i, (_, cnt) in enumerate(per_frame) if cnt["vo_landmarks_added"] > 0)
    pts, cnt = per_frame[k]
    both = np.intersect1d(pts["cam0"].point_ids, pts["cam1"].point_ids)
    assert cnt["vo_stereo_triangulated"] == both.size > 50
    assert cnt["vo_landmarks_added"] == both.size
    assert cnt["vo_observations"] == 2 * both.size
    # the next frame: one observation per camera and point in the problem
    pts2, cnt2 = per_frame[k + 1]
    n2 = sum(int(np.isin(pts2[cam].point_ids, both).sum()) for cam in CAMS)
    assert cnt2["vo_observations"] - cnt["vo_observations"] - 2 * (
        cnt2["vo_landmarks_added"] - cnt["vo_landmarks_added"]) == n2
    # the points against the truth
    p, has = m.positions(map_ids)
    assert has.sum() > 100
    e_pts = np.linalg.norm(p[has] - rec.landmarks_w[lm][has], axis=1)
    assert np.median(e_pts) < 0.01, np.median(e_pts)
    ate = float(np.sqrt(np.mean(err**2)))
    assert ate < 0.002, ate
