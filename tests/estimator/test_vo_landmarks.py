"""Map point reprojection factors in the MHE (tagvio.estimator.landmarks), on exact synthetic
observations of the simulator's true landmarks (no rendering: fast)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.keys import X
from tagvio.estimator.landmarks import L, MapPointModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.mapping.mappoint import PointState
from tagvio.sim import generate, load_scenario

from ._helpers import finished_position_errors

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
         use_points: bool = True, seed: int = 0, shift_px_during_s: tuple[float, float] | None = None):
    """Run the MHE with (optionally) map point observations of 150 true landmarks (map positions
    perturbed by 10 cm); tags only until ``tags_until_s`` (None: always); every pixel 80 px off
    during ``shift_px_during_s`` (from, to: seconds after the first frame)."""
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
    est.test_statuses = []  # type: ignore[attr-defined]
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
        s_since = (t - t_first) * 1e-9
        if shift_px_during_s is not None and shift_px_during_s[0] <= s_since < shift_px_during_s[1]:
            uv = uv + np.array([80.0, 0.0])
        ids = map_ids[vis]
        m.add_observations(ids, t, cam, uv[vis])
        res = FrontendResult(t, cam, ids, uv[vis], np.zeros((ids.size, 2)), np.ones(ids.size, bool),
                             np.zeros(0, np.int64), False, "none", "ok", {}, {})
        tags = {cam: dets[t]} if t in dets and (tags_until_s is None or (t - t_first) * 1e-9 < tags_until_s) \
            else {}
        r = est.add_frame(FrameMeasurements(t, tags, {cam: res} if use_points else {}))
        est.test_statuses.append(r.status)  # type: ignore[attr-defined]
        for s in r.marginalized:
            states[s.t_ns] = s.T_w_b
    err = finished_position_errors(est, states, rec.pose_at)
    return est, m, map_ids, lm_ids, err, p0


@pytest.mark.parametrize("policy", ["marginalize", "condition"])
def test_points_refine_and_keep_tracking_without_tags(rec, policy: str) -> None:  # type: ignore[no-untyped-def]
    """Tags only for the first 1.5 s: with map points the estimate stays within centimetres,
    without them it drifts on the IMU alone; map positions are refined toward the truth."""
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3, vo_marginalization=policy)
    est, m, map_ids, lm_ids, err, p0 = _run(rec, cfg, tags_until_s=2.0)
    _, _, _, _, err_imu, _ = _run(rec, cfg, tags_until_s=2.0, use_points=False)
    assert est.counts["reinitializations"] == 0
    assert est.counts["vo_observations"] > 5000
    # measured: max 6 mm (marginalize), 1.1 mm (condition), IMU alone 44 mm
    assert np.max(err) < {"marginalize": 0.012, "condition": 0.005}[policy], np.max(err)
    if policy == "condition":  # the states' prior stays without landmarks (sparse)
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
    # perturbed by 10 cm RMS (median 9 cm); refined (measured: median 4.8 cm marginalize, 2 mm condition)
    assert np.median(e_final) < 0.7 * np.median(e0), (np.median(e_final), np.median(e0))
    if policy == "condition":  # landmarks keep the information of their whole track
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
                       match="vo_marginalization must be 'condition' or 'marginalize', got 'sometimes'"):
        EstimatorConfig(vo_marginalization="sometimes")
    for retired in ("keep", "drop"):  # retired policies say why and what to use instead
        with pytest.raises(ConfigError, match=rf"vo_marginalization '{retired}' was retired: .*; "
                                              r"use 'condition' \(the default\) or 'marginalize' "
                                              r"\(docs/vo\.md\)"):
            EstimatorConfig(vo_marginalization=retired)
    with pytest.raises(ConfigError, match=r"estimator\.vo_conditioned_sigma_px must be a positive number"):
        EstimatorConfig(vo_conditioned_sigma_px=0.0)
    with pytest.raises(ConfigError, match=r"vo_condition_refresh must be a number >= 0, got -0\.1"):
        EstimatorConfig(vo_condition_refresh=-0.1)
    with pytest.raises(ConfigError, match="vo_min_views must be an integer >= 2"):
        EstimatorConfig(vo_min_views=1)
    with pytest.raises(ConfigError, match=r"estimator\.vo_gate_sigma_px must be a positive number"):
        EstimatorConfig(vo_gate_sigma_px=-1.0)
    assert replace(EstimatorConfig(), vo_chi2_gate=9.21).vo_chi2_gate == 9.21


K3 = (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.02)  # EuRoC cam0's lens with a k3


def test_k3_camera_tags_points_and_points_alone() -> None:
    """A radtan camera with k3 (no gtsam calibration: map points through the undistorted factor,
    tag corners through the fused factor, both on the numpy model the simulator renders with):
    tags alone, tags with map points, and map points alone after 2 s of tags, against the truth."""
    over = {"cameras": [{"name": "cam0", "preset": "euroc_cam0", "rate_hz": 20.0,
                         "distortion_coefficients": list(K3)}]}
    rec = generate(load_scenario("default", over), seed=0, duration_s=DURATION_S)
    assert rec.rig.cameras[0].camera.dist_coeffs == K3
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3)
    rms = {}
    for name, until, points in (("tags", None, False), ("tags+vo", None, True), ("vo", 2.0, True)):
        est, _, _, _, err, _ = _run(rec, cfg, tags_until_s=until, use_points=points)
        assert est.counts["reinitializations"] == 0
        assert (est.counts["vo_observations"] > 5000) == points
        rms[name] = float(np.sqrt(np.mean(err**2)))
    print({k: f"{v * 1e3:.2f} mm" for k, v in rms.items()})
    # measured: 0.52, 0.43 and 0.84 mm
    assert rms["tags"] < 0.001 and rms["tags+vo"] < 0.001 and rms["vo"] < 0.002, rms


def test_vo_detects_divergence_from_the_map_points_reprojection(rec) -> None:  # type: ignore[no-untyped-def]
    """Without tags (after 2 s) the tag corners cannot tell a diverged estimate: the map points'
    pixels 80 px off for 0.5 s (a wrong clock, a broken frontend), which the IMU does not follow,
    must restart the estimator within 3 frames, saying why."""
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3)
    est, *_ = _run(rec, cfg, tags_until_s=2.0, shift_px_during_s=(3.0, 3.5))
    statuses = est.test_statuses
    first = next((k for k, s in enumerate(statuses) if "diverged" in s), None)
    assert first is not None, "no divergence detected"
    cam = rec.rig.cameras[0].name
    t = rec.frame_times_ns[cam]
    k_shift = int(np.searchsorted((t - t[0]) * 1e-9, 3.0))
    assert k_shift + 2 <= first <= k_shift + 3, (k_shift, first, statuses[first])
    prefix = "reinitialized: diverged (newest map points reproject with"
    assert statuses[first].startswith(prefix), statuses[first]
    assert est.counts["divergences"] >= 1


def test_a_state_dropped_without_measurements_leaves_nothing_behind(rec) -> None:  # type: ignore[no-untyped-def]
    """Without an IMU a frame whose observations build no factor (here: only first sightings of
    new points, no tags) gets no state, and the next frame takes its state number. The map point
    model must forget that frame: no entry among the window's states, and no observation of its
    pixels under the state number the next frame then holds (a measurement of another time)."""
    from dataclasses import replace as dc_replace

    rng = np.random.default_rng(0)
    cam = rec.rig.cameras[0].name
    times = rec.frame_times_ns[cam].tolist()[:40]
    dets = {int(d.t_ns): d for d in rec.tag_detections[cam]}
    ok, _ = _observe(rec, times[20], np.arange(len(rec.landmarks_w)), rng, 0.0)
    lm_b = np.flatnonzero(ok)[:60]  # the points first seen at frame 20
    m = Map()
    ids_b = m.add_candidates(times[0], cam, np.zeros((lm_b.size, 2)))
    m.set_positions(ids_b, rec.landmarks_w[lm_b] + rng.normal(0.0, 0.02, (lm_b.size, 3)), times[0])
    cfg = EstimatorConfig(pixel_sigma_px=0.3, vo_pixel_sigma_px=0.3)
    est = MovingHorizonEstimator(dc_replace(rec.rig, imu=None), rec.tag_map, cfg)
    model = MapPointModel(m, cfg)
    est.add_model(model)
    dropped_uv: dict[int, np.ndarray] = {}
    statuses = []
    for k, t in enumerate(times):
        pts = {}
        if k >= 20:
            vis, uv = _observe(rec, t, lm_b, rng, 0.3)
            ids = ids_b[vis]
            m.add_observations(ids, t, cam, uv[vis])
            pts = {cam: FrontendResult(t, cam, ids, uv[vis], np.zeros((ids.size, 2)), np.ones(ids.size, bool),
                                       np.zeros(0, np.int64), False, "none", "ok", {}, {})}
            if k == 20:
                dropped_uv = {int(i): u for i, u in zip(ids, uv[vis])}
        tags = {cam: dets[t]} if t in dets and k != 20 else {}
        statuses.append(est.add_frame(FrameMeasurements(t, tags, pts)).status)
        if k == 20:
            assert statuses[-1] == "skipped: no usable measurement"
            window_keys = {int(key) for key in est.window.values.keys()}
            assert set(model._alive) <= window_keys
    assert all(s == "ok" for s in statuses[21:]), statuses[21:]
    assert model.n_landmarks > 20
    tab = model._obs
    for pid in list(model._lm) + list(model._pending):
        track = model._lm[pid].track if pid in model._lm else model._pending[pid]
        for r in track.rows:
            assert not np.array_equal(tab.uv[r], dropped_uv.get(pid)), (pid, "a pixel of the dropped frame")
    assert set(model._alive) == {int(X(i)) for i, _ in est.horizon.slots}
