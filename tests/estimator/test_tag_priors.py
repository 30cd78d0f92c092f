"""Map tags with a prior (``tags.yaml``'s ``position_sigma_m`` / ``rotation_sigma_rad``): the
prior factors' errors, Jacobians and whitening, and their estimation on the simulator by the
moving horizon estimator and the full batch (perturbed tags recovered, fixed tags fixed, a tiny
prior holds the given pose)."""

from __future__ import annotations

from dataclasses import replace

import gtsam
import numpy as np
import pytest

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.tag_priors import FIXED_BELOW, PriorTag, tag_prior_factors
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import TagMap, TagSpec
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe

SIGMA = 0.3  # the simulator's detection noise (px)
MOVED = [("tag36h11", k) for k in (100, 101, 102, 103)]  # the 0.2 m tags beside the grid


def _pose_err(T_true: np.ndarray, T_est: np.ndarray) -> tuple[float, float]:
    d = np.linalg.inv(T_true) @ T_est
    ang = np.degrees(np.arccos(np.clip((np.trace(d[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return float(np.linalg.norm(d[:3, 3])), float(ang)


def _prior_tag() -> PriorTag:
    T = se3_exp(np.array([0.3, -0.2, 0.9, 1.0, 2.0, 0.5]))
    return PriorTag(0.1, T, np.array([0.01, 0.02, 0.04]), np.array([0.05, 0.1, 0.2]))


def test_prior_errors_are_per_map_axis_and_per_tag_axis_whitened_by_the_sigmas() -> None:
    p = _prior_tag()
    f_pos, f_rot = tag_prior_factors(7, p)
    v = gtsam.Values()
    # a position offset along the map's x: the position error is that offset over sigma x
    T = p.T_m_t.copy()
    T[:3, 3] += [0.005, 0.0, 0.0]
    v.insert(7, gtsam.Pose3(T))
    np.testing.assert_allclose(f_pos.whitenedError(v), [0.5, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(f_rot.whitenedError(v), np.zeros(3), atol=1e-12)
    # a rotation about the tag's own y axis (right perturbation): the rotation error along y
    v.update(7, gtsam.Pose3(p.T_m_t @ se3_exp(np.array([0.0, 0.03, 0.0, 0.0, 0.0, 0.0]))))
    np.testing.assert_allclose(f_rot.whitenedError(v), [0.0, 0.3, 0.0], atol=1e-12)
    np.testing.assert_allclose(f_pos.whitenedError(v), np.zeros(3), atol=1e-12)
    # the cost is half the squared whitened error
    assert f_rot.error(v) == pytest.approx(0.5 * 0.3**2, rel=1e-12)


def test_prior_jacobians_match_numeric_derivatives() -> None:
    p = _prior_tag()
    T = gtsam.Pose3(p.T_m_t @ se3_exp(np.array([0.2, -0.1, 0.3, 0.05, -0.02, 0.04])))
    for f in tag_prior_factors(7, p):
        v = gtsam.Values()
        v.insert(7, T)
        J = f.linearize(v).jacobian()[0]  # whitened Jacobian, right perturbation of the tag pose
        e0 = f.whitenedError(v)
        num = np.zeros((3, 6))
        h = 1e-6
        for k in range(6):
            d = np.zeros(6)
            d[k] = h
            vp = gtsam.Values()
            vp.insert(7, T.retract(d))
            vm = gtsam.Values()
            vm.insert(7, T.retract(-d))
            num[:, k] = (f.whitenedError(vp) - f.whitenedError(vm)) / (2 * h)
        np.testing.assert_allclose(J, num, atol=1e-6)
        # gtsam's linearization is -(whitened error) on the right-hand side
        np.testing.assert_allclose(f.linearize(v).jacobian()[1], -e0, atol=1e-12)


def test_registry_makes_a_prior_tag_a_variable_at_first_use_only() -> None:
    rec = generate(load_scenario("default"), seed=1, duration_s=0.2)
    spec = rec.tag_map.tags[0]
    tm = TagMap((replace(spec, position_sigma_m=(0.01,) * 3, rotation_sigma_rad=(0.02,) * 3),
                 *rec.tag_map.tags[1:]))
    st = StaticRegistry(rec.rig, tm, EstimatorConfig())
    assert spec.key in st.map_tag_keys and st.prior_tag_keys == (spec.key,)
    slot = st.tag(spec.key)  # a look-up (PnP, checks): the map pose, no variable yet
    assert slot is not None and slot.key is None
    np.testing.assert_array_equal(slot.T_w_t, spec.T_m_t)
    assert st.take_pending()[0].size() == 0
    slot = st.tag(spec.key, create=True)
    assert slot is not None and slot.key is not None
    vals, facs = st.take_pending()
    assert vals.size() == 1 and len(facs) == 2
    again = st.tag(spec.key, create=True)
    assert again is not None and again.key == slot.key
    assert st.take_pending()[0].size() == 0  # made once
    fixed = rec.tag_map.tags[1]
    s2 = st.tag(fixed.key, create=True)
    assert s2 is not None and s2.key is None  # a tag without a prior stays a constant


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=6.0)


def _perturbed_map(rec: Recording, pos_sigma: float, rot_sigma: float, off_m: float = 0.03,
                   off_deg: float = 2.0) -> tuple[TagMap, dict]:
    rng = np.random.default_rng(3)
    specs = []
    given = {}
    for t in rec.tag_map.tags:
        if t.key in MOVED:
            d = np.r_[rng.normal(0, 1, 3), rng.normal(0, 1, 3)]
            d[:3] *= np.radians(off_deg) / np.linalg.norm(d[:3])
            d[3:] *= off_m / np.linalg.norm(d[3:])  # 3 cm, 2 deg off the truth by default
            T = t.T_m_t @ se3_exp(d)
            given[t.key] = T
            specs.append(replace(t, T_m_t=T, position_sigma_m=(pos_sigma,) * 3,
                                 rotation_sigma_rad=(rot_sigma,) * 3))
        else:
            specs.append(t)
    return TagMap(tuple(specs)), given


def test_mhe_and_batch_recover_perturbed_prior_tags_and_keep_fixed_tags(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)
    tm, given = _perturbed_map(rec, 0.1, 0.1)
    truth = {t.key: t.T_m_t for t in rec.tag_map.tags}
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA)
    est = MovingHorizonEstimator(rec.rig, tm, cfg)
    states, _ = run_mhe(est, rec.imu, frames)
    st = est.static_parameters()
    assert st.prior_tags == tuple(sorted(MOVED)) and st.estimated_tags == ()
    seen = {(d.family, d.tag_id) for f in frames for m in f.tags.values() for d in m.detections}
    for key in MOVED:
        before = _pose_err(truth[key], given[key])
        after = _pose_err(truth[key], st.tags[key])
        print(f"{key}: given {before[0] * 1e3:.1f} mm {before[1]:.2f} deg -> "
              f"MHE {after[0] * 1e3:.2f} mm {after[1]:.3f} deg")
        assert key in seen
        assert after[0] < 3e-3 and after[1] < 0.3
    for t in rec.tag_map.tags:
        if t.key not in MOVED:  # fixed tags stay exactly where the map has them
            np.testing.assert_array_equal(st.tags[t.key], t.T_m_t)
    assert np.median(position_errors(states, rec.pose_at)) < 2e-3
    cov = est.covariance_static()
    assert all(f"T_w_t:{f}:{i}" in cov for f, i in MOVED)

    res = run_full_batch(rec.rig, tm, rec.imu, frames, cfg)
    assert res.static.prior_tags == tuple(sorted(MOVED))
    for key in MOVED:
        dt, dr = _pose_err(truth[key], res.static.tags[key])
        print(f"{key}: batch {dt * 1e3:.2f} mm {dr:.3f} deg")
        assert dt < 2e-3 and dr < 0.3
    for t in rec.tag_map.tags:
        if t.key not in MOVED:
            np.testing.assert_array_equal(res.static.tags[t.key], t.T_m_t)


def test_a_tight_prior_holds_the_given_pose(rec: Recording) -> None:
    """Tags 30 mm / 2 deg off with sigmas of 0.2 mm / 0.2 mrad (3 s of data): the rotation stays
    at the given one and the position moves less than halfway to the truth (measured 8-12 mm: the
    corners locate a tag to about 0.25 mm here, the prior and the data meet in between); sigmas
    of at most FIXED_BELOW make the tags constants at the given poses."""
    frames = frames_from(rec.tag_detections)[:60]
    tm, given = _perturbed_map(rec, 2e-4, 2e-4)
    est = MovingHorizonEstimator(rec.rig, tm, EstimatorConfig(pixel_sigma_px=SIGMA))
    run_mhe(est, rec.imu, frames)
    st = est.static_parameters()
    assert st.prior_tags == tuple(sorted(MOVED))
    for key in MOVED:
        dt, dr = _pose_err(given[key], st.tags[key])
        assert dt < 0.015 and dr < 0.05
    tm, given = _perturbed_map(rec, FIXED_BELOW, FIXED_BELOW)
    est = MovingHorizonEstimator(rec.rig, tm, EstimatorConfig(pixel_sigma_px=SIGMA))
    run_mhe(est, rec.imu, frames)
    st = est.static_parameters()
    assert st.prior_tags == ()
    for key in MOVED:
        np.testing.assert_array_equal(st.tags[key], given[key])


def test_tag_spec_prior_reaches_the_registry_sigmas() -> None:
    spec = TagSpec("tag36h11", 3, 0.1, np.eye(4), (0.01, 0.02, 0.03), (0.1, 0.2, 0.3))
    p = PriorTag.of(spec)
    np.testing.assert_array_equal(p.position_sigma_m, [0.01, 0.02, 0.03])
    np.testing.assert_array_equal(p.rotation_sigma_rad, [0.1, 0.2, 0.3])
    f_pos, f_rot = tag_prior_factors(1, p)
    np.testing.assert_allclose(f_pos.noiseModel().sigmas(), [0.01, 0.02, 0.03])
    np.testing.assert_allclose(f_rot.noiseModel().sigmas(), [0.1, 0.2, 0.3])


def test_prior_tags_survive_a_reinitialization_with_their_prior_once_in_the_batch(rec: Recording) -> None:
    """An IMU hole re-initializes the estimator: the prior tags go on from their estimate with
    the same variable and, as prior, their marginal in the last window (measured: 0.07-0.22 deg
    at the end, as without the hole; with the map's prior again 0.98 deg); the full batch holds
    each map prior once."""
    from tagvio.io.records import ImuData

    frames = frames_from(rec.tag_detections)
    keep = (rec.imu.t_ns < rec.imu.t_ns[0] + 3_000_000_000) | (rec.imu.t_ns > rec.imu.t_ns[0] + 3_800_000_000)
    imu = ImuData(rec.imu.t_ns[keep], rec.imu.gyro[keep], rec.imu.accel[keep])
    tm, _ = _perturbed_map(rec, 0.1, 0.1)
    truth = {t.key: t.T_m_t for t in rec.tag_map.tags}
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA)
    res = run_full_batch(rec.rig, tm, imu, frames, cfg)
    assert res.counts["reinitializations"] >= 1
    for key in MOVED:
        dt, dr = _pose_err(truth[key], res.static.tags[key])
        assert dt < 3e-3 and dr < 0.3
    est = MovingHorizonEstimator(rec.rig, tm, cfg, keep_history=True)
    run_mhe(est, imu, frames)
    assert est.counts["reinitializations"] >= 1
    n_priors = sum(isinstance(r.factor, (gtsam.PoseTranslationPrior3D, gtsam.PoseRotationPrior3D))
                   for r in est.history_factors)
    assert n_priors == 2 * len(MOVED)
    prior_keys = set(est.statics.prior_tags.values())
    assert not any(isinstance(r.factor, gtsam.PriorFactorPose3) and set(r.keys) & prior_keys
                   for r in est.history_factors)  # the restart priors stay out of the history
    for key in prior_keys:  # each tag of the new window has a prior: its marginal from the last
        assert any(set(r.keys) == {key} for r in est.window.records)  # window, or the map's
    for key in MOVED:
        dt, dr = _pose_err(truth[key], est.static_parameters().tags[key])
        assert dt < 2e-3 and dr < 0.3


def test_prior_tags_far_off_their_given_pose_start_from_the_data(rec: Recording) -> None:
    """Tags given 0.5 m / 10 deg off (sigmas 1 m / 0.5 rad): the start-up PnP keeps to the tags
    that agree (the fixed grid), each prior tag starts from its first sighting, and the estimate
    recovers the truth as from a few centimetres off."""
    frames = frames_from(rec.tag_detections)
    tm, _ = _perturbed_map(rec, 1.0, 0.5, off_m=0.5, off_deg=10.0)
    truth = {t.key: t.T_m_t for t in rec.tag_map.tags}
    est = MovingHorizonEstimator(rec.rig, tm, EstimatorConfig(pixel_sigma_px=SIGMA))
    states, _ = run_mhe(est, rec.imu, frames)
    assert est.counts["prior_tags_started_from_data"] == len(MOVED)
    assert est.counts.get("divergences", 0) == 0
    # the frames of the IMU's first 0.25 s wait for the start (their tags gave a pose: not solved
    # back by estimator/prestart.py, which takes the frames before the anchor is seen)
    waited = est.counts["frames_waiting_for_initialization"]
    assert est.counts["prestart_states"] == 0
    assert len(states) == len(frames) - waited
    assert est.counts["frames_waiting_for_initialization"] <= 5
    st = est.static_parameters()
    for key in MOVED:
        dt, dr = _pose_err(truth[key], st.tags[key])
        assert dt < 3e-3 and dr < 0.3
    assert np.median(position_errors(states, rec.pose_at)) < 2e-3


def test_tagslam_case_tags_given_far_off_with_priors_move_to_fit_the_data(tagslam_case) -> None:  # type: ignore[no-untyped-def]
    """TagSLAM's test_2 (real detections, cam0): its 12 tags besides the fixed tag 306 given
    0.9 m / 10 deg away from TagSLAM's estimate of them, with priors of 1 m / 0.5 rad. tagvio
    moves them back to within 3 cm / 3 deg of TagSLAM's estimates (measured over 100 frames:
    10.9 mm median, 23 mm / 2.0 deg at most; TagSLAM used both cameras and all 817 frames) with
    corners at 0.18 px RMS. With the same poses fixed the run cannot fit (measured over 200
    frames: 48 divergences, 175 px RMS)."""
    from tagvio.io.calibration import SensorRig

    from ._tagslam import tagslam_detections, tagslam_rig, tf_poses

    case = tagslam_case(2)
    ref = {int(k[4:]): T for k, T in tf_poses(case / "reference.bag", "perch", "tag_").items()}
    frames = frames_from(tagslam_detections(case, {"cam0": "/stereo/left/tags"}))
    k0 = next(k for k, f in enumerate(frames) if any(d.tag_id == 306 for d in f.tags["cam0"].detections))
    frames = frames[k0:k0 + 100]
    rng = np.random.default_rng(1)
    specs = []
    for tid, T in sorted(ref.items()):
        if tid == 306:  # tagslam.yaml: tag 306 at the origin, fixed
            specs.append(TagSpec("tag36h11", tid, 0.16, np.eye(4)))
            continue
        d = np.r_[rng.normal(0, 1, 3), rng.normal(0, 1, 3)]
        d[:3] *= np.radians(10.0) / np.linalg.norm(d[:3])
        d[3:] *= 0.9 / np.linalg.norm(d[3:])
        specs.append(TagSpec("tag36h11", tid, 0.16, T @ se3_exp(d), (1.0,) * 3, (0.5,) * 3))
    rig = SensorRig(None, tagslam_rig(case).cameras[:1])
    est = MovingHorizonEstimator(rig, TagMap(tuple(specs)), EstimatorConfig(use_imu=False))
    states, _ = run_mhe(est, None, frames)
    assert len(states) == len(frames) and est.counts.get("divergences", 0) == 0
    st = est.static_parameters()
    seen = {d.tag_id for f in frames for d in f.tags["cam0"].detections}
    errs = np.array([_pose_err(ref[tid], st.tags[("tag36h11", tid)]) for tid in sorted(seen - {306})])
    print(f"test_2 tags given 0.9 m off: now {np.median(errs[:, 0]) * 1e3:.1f} mm median, "
          f"{errs[:, 0].max() * 1e3:.1f} mm max from TagSLAM's; corners {est.reprojection_rms_px:.2f} px")
    assert errs[:, 0].max() < 0.03 and errs[:, 1].max() < 3.0
    assert est.reprojection_rms_px < 0.5
