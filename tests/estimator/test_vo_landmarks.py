"""Map point reprojection factors in the MHE (tagvio.estimator.landmarks), on exact synthetic
observations of the simulator's true landmarks (no rendering: fast)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.landmarks import L, MapPointModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.mapping.mappoint import PointState
from tagvio.sim import generate, load_scenario

DURATION_S = 5.0


@pytest.fixture(scope="module")
def rec():  # type: ignore[no-untyped-def]
    return generate(load_scenario("default"), seed=0, duration_s=DURATION_S)


def _observe(rec, t_ns: int, lm_ids: np.ndarray, rng: np.random.Generator, sigma: float):  # type: ignore[no-untyped-def]
    cal = rec.rig.cameras[0]
    T_w_c = rec.pose_at(t_ns) @ np.asarray(cal.T_b_c)
    p_w = rec.landmarks_w[lm_ids]
    p_c = (np.linalg.inv(T_w_c) @ np.c_[p_w, np.ones(len(p_w))].T).T[:, :3]
    uv, valid = cal.camera.project(p_c)
    ok = valid & (p_c[:, 2] > 0.3) & cal.camera.in_image(uv, margin=20.0)
    uv = uv + rng.normal(0.0, sigma, uv.shape)
    return ok, uv


def _run(rec, config: EstimatorConfig, *, tags_until_s: float | None, outlier_id: int | None = None,  # type: ignore[no-untyped-def]
         use_points: bool = True, seed: int = 0):
    """Run the MHE with (optionally) map point observations of 150 true landmarks (map positions
    perturbed by 10 cm); tags only until ``tags_until_s`` (None: always)."""
    rng = np.random.default_rng(seed)
    cam = rec.rig.cameras[0].name
    t_first = int(rec.frame_times_ns[cam][0])
    T_w_c0 = rec.pose_at(int(rec.frame_times_ns[cam][len(rec.frame_times_ns[cam]) // 2]))
    # 150 landmarks seen from the middle of the run: their map points
    ok, _ = _observe(rec, int(rec.frame_times_ns[cam][len(rec.frame_times_ns[cam]) // 2]),
                     np.arange(len(rec.landmarks_w)), rng, 0.0)
    del T_w_c0
    lm_ids = np.flatnonzero(ok)
    lm_ids = lm_ids[rng.permutation(lm_ids.size)[:150]]
    m = Map()
    map_ids = m.add_candidates(t_first, cam, np.zeros((lm_ids.size, 2)))
    p0 = rec.landmarks_w[lm_ids] + rng.normal(0.0, 0.1 / np.sqrt(3), (lm_ids.size, 3))
    m.set_positions(map_ids, p0, t_first)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, config)
    model = MapPointModel(m, config)
    if use_points:
        est.add_model(model)
    imu = rec.imu
    j = 0
    states = {}
    dets = {int(d.t_ns): d for d in rec.tag_detections[cam]}
    for t in rec.frame_times_ns[cam].tolist():
        while j < len(imu.t_ns) and imu.t_ns[j] <= t:
            est.add_imu(ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j]))
            j += 1
        vis, uv = _observe(rec, t, lm_ids, rng, 0.3)
        if outlier_id is not None:
            k = int(np.flatnonzero(map_ids == outlier_id)[0])
            uv[k] += 25.0  # a gross mismatch in every frame
        ids = map_ids[vis]
        m.add_observations(ids, t, cam, uv[vis])
        res = FrontendResult(t, cam, ids, uv[vis], np.zeros((ids.size, 2)), np.ones(ids.size, bool),
                             np.zeros(0, np.int64), False, "none", "ok", {}, {})
        tags = {cam: dets[t]} if t in dets and (tags_until_s is None or (t - t_first) * 1e-9 < tags_until_s) \
            else {}
        r = est.add_frame(FrameMeasurements(t, tags, {cam: res} if use_points else {}))
        for s in r.marginalized:
            states[s.t_ns] = s.T_w_b
    for s in est.finish():
        states[s.t_ns] = s.T_w_b
    ts = sorted(states)
    err = np.array([np.linalg.norm(states[t][:3, 3] - rec.pose_at(t)[:3, 3]) for t in ts])
    return est, m, map_ids, lm_ids, err, p0


@pytest.mark.parametrize("policy", ["marginalize", "drop", "keep", "condition"])
def test_points_refine_and_keep_tracking_without_tags(rec, policy: str) -> None:  # type: ignore[no-untyped-def]
    """Tags only for the first 1.5 s: with map points the estimate stays within centimetres,
    without them it drifts on the IMU alone; map positions are refined toward the truth."""
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3, vo_marginalization=policy)
    est, m, map_ids, lm_ids, err, p0 = _run(rec, cfg, tags_until_s=2.0)
    _, _, _, _, err_imu, _ = _run(rec, cfg, tags_until_s=2.0, use_points=False)
    assert est.counts["reinitializations"] == 0
    assert est.counts["vo_observations"] > 5000
    # measured: max 6 mm (marginalize), 25 mm (drop), 2.3 mm (keep), 1.1 mm (condition), IMU alone 44 mm
    assert np.max(err) < {"marginalize": 0.012, "drop": 0.035, "keep": 0.005, "condition": 0.005}[policy], \
        np.max(err)
    if policy in ("drop", "condition"):  # the states' prior stays without landmarks (sparse)
        lm_keys = [k for r in est.window.records if r.kind == "marginal" for k in r.keys
                   if gtsam.Symbol(k).chr() == ord("l")]
        assert not lm_keys
    if policy == "condition":
        assert est.counts["vo_obs_conditioned"] > 5000
    assert np.max(err_imu) > 1.25 * np.max(err), (np.max(err_imu), np.max(err))
    pts = {p.id: p for p in m.points() if p.has_position}
    tracked = [i for i, pid in enumerate(map_ids) if pid in pts and pts[pid].state == PointState.TRACKED]
    assert len(tracked) > 50
    e0 = np.linalg.norm(p0[tracked] - rec.landmarks_w[lm_ids[tracked]], axis=1)
    e_final = np.array([np.linalg.norm(pts[map_ids[i]].p_w_l - rec.landmarks_w[lm_ids[i]]) for i in tracked])
    # perturbed by 10 cm RMS (median 9 cm); refined (measured: median 4.8 cm marginalize, 2 mm keep)
    assert np.median(e_final) < 0.7 * np.median(e0), (np.median(e_final), np.median(e0))
    if policy in ("keep", "condition"):  # landmarks keep the information of their whole track
        assert np.median(e_final) < 0.01


def test_conditioned_priors_refreshed_lazily_keep_the_accuracy(rec) -> None:  # type: ignore[no-untyped-def]
    """``vo_condition_refresh``: most conditioning steps leave a landmark's prior in the problem
    as it is (its information grew by less than the fraction since); the estimate and the map
    stay as good as with a prior replaced at every step (measured: max error 1.1 mm both)."""
    errs, meds = {}, {}
    for refresh in (0.0, 0.25):
        cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3, vo_condition_refresh=refresh)
        est, m, map_ids, lm_ids, err, _ = _run(rec, cfg, tags_until_s=2.0)
        deferred, conditioned = est.counts["vo_priors_deferred"], est.counts["vo_obs_conditioned"]
        if refresh == 0.0:
            assert deferred == 0
        else:
            assert deferred > 0.5 * conditioned, (deferred, conditioned)
        pts = {p.id: p for p in m.points() if p.has_position and p.state == PointState.TRACKED}
        e = [np.linalg.norm(pts[pid].p_w_l - rec.landmarks_w[lm_ids[i]]) for i, pid in enumerate(map_ids)
             if pid in pts]
        errs[refresh], meds[refresh] = float(np.max(err)), float(np.median(e))
    assert errs[0.25] < 0.005 and errs[0.25] < 1.3 * errs[0.0], errs
    assert meds[0.25] < 0.01 and meds[0.25] < 1.3 * meds[0.0], meds


def test_gross_mismatch_is_gated_and_removed_as_outlier(rec) -> None:  # type: ignore[no-untyped-def]
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3)
    m0 = Map()
    bad = int(m0.add_candidates(0, "cam0", np.zeros((1, 2)))[0])  # ids start at 0 in a new map
    est, m, _, _, err, _ = _run(rec, cfg, tags_until_s=None, outlier_id=bad)
    assert est.counts["vo_landmarks_outlier"] >= 1
    assert m.removal_counts["outlier"] >= 1
    assert bad not in m
    assert np.max(err) < 0.01


def test_stillness_start_without_tags(rec) -> None:  # type: ignore[no-untyped-def]
    """``init_without_tags``: no tag at all, the run starts still; the world is the first body
    pose, gravity-aligned: its roll and pitch equal the truth's, and VO keeps the drift small."""
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3, init_without_tags=True)
    rng = np.random.default_rng(1)
    del rng
    est = MovingHorizonEstimator(rec.rig, None, cfg)
    cam = rec.rig.cameras[0].name
    imu = rec.imu
    j = 0
    t0 = int(rec.frame_times_ns[cam][5])
    while imu.t_ns[j] <= t0:
        est.add_imu(ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j]))
        j += 1
    r = est.add_frame(FrameMeasurements(t0, {}))
    assert r.status == "ok: initialized"
    R = r.state.T_w_b[:3, :3]
    Rg = rec.pose_at(t0)[:3, :3]
    z = np.array([0.0, 0.0, 1.0])
    # the body's up direction in the world agrees with the truth's within 0.5 deg
    assert np.degrees(np.arccos(np.clip((R.T @ z) @ (Rg.T @ z), -1, 1))) < 0.5


def test_without_init_option_no_tags_waits(rec) -> None:  # type: ignore[no-untyped-def]
    est = MovingHorizonEstimator(rec.rig, None, EstimatorConfig())
    r = est.add_frame(FrameMeasurements(int(rec.frame_times_ns["cam0"][5]), {}))
    assert r.status == "initializing: waiting for a frame with tag detections"


def test_factor_kinds_fixed_and_estimated_extrinsics(rec) -> None:  # type: ignore[no-untyped-def]
    """Fixed extrinsics: gtsam's GenericProjectionFactor with body_P_sensor; estimated: the
    gtsam_unstable (pose, transform, point) factor; both give the same error at the same values."""
    import gtsam_unstable

    from tagvio.estimator.statics import StaticRegistry

    cal = rec.rig.cameras[0]
    t = int(rec.frame_times_ns["cam0"][10])
    T_w_b = rec.pose_at(t)
    T_w_c = T_w_b @ np.asarray(cal.T_b_c)
    ok, _ = _observe(rec, t, np.arange(len(rec.landmarks_w)), np.random.default_rng(0), 0.0)
    p = rec.landmarks_w[np.flatnonzero(ok)[0]]
    uv, _ = cal.camera.project((np.linalg.inv(T_w_c) @ np.r_[p, 1.0])[None, :3])
    errs = []
    for ext in ((), ("cam0",)):
        cfg = EstimatorConfig(estimate_extrinsics=ext)
        st = StaticRegistry(rec.rig, rec.tag_map, cfg)
        model = MapPointModel(Map(), cfg)
        f = model.factor("cam0", uv[0] + [1.0, -2.0], int(gtsam.symbol("x", 0)), L(0), st)
        assert isinstance(f, gtsam_unstable.ProjectionFactorPPPCal3DS2 if ext else
                          gtsam.GenericProjectionFactorCal3DS2)
        v = gtsam.Values()
        v.insert(int(gtsam.symbol("x", 0)), gtsam.Pose3(T_w_b))
        v.insert(L(0), p)
        vals, _ = st.take_pending()
        v.insert(vals)
        errs.append(np.asarray(f.unwhitenedError(v)))
    np.testing.assert_allclose(errs[0], errs[1], atol=1e-9)
    np.testing.assert_allclose(np.abs(errs[0]), [1.0, 2.0], atol=1e-6)


def test_config_rejects_bad_vo_options() -> None:
    with pytest.raises(ConfigError,
                       match="vo_marginalization must be 'drop', 'marginalize', 'keep' or 'condition'"):
        EstimatorConfig(vo_marginalization="sometimes")
    with pytest.raises(ConfigError, match=r"estimator\.vo_conditioned_sigma_px must be a positive number"):
        EstimatorConfig(vo_conditioned_sigma_px=0.0)
    with pytest.raises(ConfigError, match=r"vo_condition_refresh must be a number >= 0, got -0\.1"):
        EstimatorConfig(vo_condition_refresh=-0.1)
    with pytest.raises(ConfigError, match="vo_min_views must be an integer >= 2"):
        EstimatorConfig(vo_min_views=1)
    with pytest.raises(ConfigError, match=r"estimator\.vo_gate_sigma_px must be a positive number"):
        EstimatorConfig(vo_gate_sigma_px=-1.0)
    assert replace(EstimatorConfig(), vo_chi2_gate=9.21).vo_chi2_gate == 9.21
