"""Camera-IMU time offset: the corner factor's Jacobians (pose, velocity, t_d, extrinsics, tags)
against numeric derivatives through gtsam's retract, and its estimation on simulated data with a
known offset (convergence, ATE with and without)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, D, T, V, X

from tagvio.errors import ConfigError, EstimatorError
from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.tag_factor import TimeOffsetTerm, exposure_pose, make_tag_corner_factor
from tagvio.estimator.types import StaticParameters
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.calibration import CameraCalibration, SensorRig
from tagvio.io.kalibr import read_kalibr_camchain
from tagvio.pipeline.outputs import RunOutputs, static_to_json
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, run_mhe
from .test_tag_factor import CAM_EQUI, CAM_RADTAN, _data, _scene

TRUE_OFFSET_S = 0.005
SIGMA = 0.3  # the simulator's detection noise (px)


def _values(T_w_b, T_b_c, tags, v_w, t_d) -> gtsam.Values:  # type: ignore[no-untyped-def]
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T_w_b))
    v.insert(V(0), np.asarray(v_w, dtype=np.float64))
    v.insert(D(0), np.array([t_d]))
    v.insert(C(0), gtsam.Pose3(T_b_c))
    v.insert(T(1), gtsam.Pose3(tags[1]))
    v.insert(T(2), gtsam.Pose3(tags[2]))
    return v


def _perturbed(v: gtsam.Values, key: int, d: np.ndarray) -> gtsam.Values:
    out = gtsam.Values(v)
    if key in (V(0), D(0)):
        out.update(key, np.asarray(v.atVector(key)) + d)
    else:
        out.update(key, v.atPose3(key).retract(d))
    return out


@pytest.mark.parametrize("camera", [CAM_RADTAN, CAM_EQUI], ids=["radtan", "equidistant"])
@pytest.mark.parametrize("t_d", [0.03, -0.004])
@pytest.mark.parametrize("variable_tags", [True, False], ids=["general", "fused"])
def test_jacobians_match_numeric_derivatives_through_retract(
    camera: PinholeCamera, t_d: float, variable_tags: bool
) -> None:
    """With tags estimated online (the general path) or all tags constants (the fused projection
    at the exposure pose, as in a calibration)."""
    rng = np.random.default_rng(11)
    T_w_b, T_b_c, tags = _scene(rng)
    base = _data(camera, T_w_b, T_b_c, tags, (False, variable_tags, variable_tags), True, rng)
    omega_b = np.array([0.8, -1.5, 0.6])  # rad/s
    v_w = np.array([0.7, -0.4, 1.1])  # m/s
    data = replace(base, time_offset=TimeOffsetTerm(D(0), V(0), omega_b))
    f = make_tag_corner_factor(data, sigma_px=0.7, huber_k=1e9)
    v = _values(T_w_b, T_b_c, tags, v_w, t_d)
    blocks = [(X(0), 6), (V(0), 3), (D(0), 1), (C(0), 6)] + ([(T(1), 6), (T(2), 6)] if variable_tags else [])
    assert [int(k) for k in f.keys()] == [k for k, _ in blocks]
    A, _ = f.linearize(v).jacobian()
    assert A.shape == (2 * data.n_corners, sum(d for _, d in blocks))
    # the offset moves the corners by pixels: the exposure pose matters
    plain = make_tag_corner_factor(base, sigma_px=0.7, huber_k=1e9)
    assert np.abs(f.unwhitenedError(v) - plain.unwhitenedError(v)).max() > 0.5
    eps = 1e-6
    col = 0
    for key, dim in blocks:
        for j in range(dim):
            d = np.zeros(dim)
            d[j] = eps
            num = (f.unwhitenedError(_perturbed(v, key, d)) - f.unwhitenedError(_perturbed(v, key, -d))) / (
                2 * eps
            )
            np.testing.assert_allclose(A[:, col], num, rtol=1e-5, atol=1e-6, err_msg=f"key {key} col {j}")
            col += 1


def test_huber_weights_apply_per_corner_with_the_offset() -> None:
    rng = np.random.default_rng(12)
    T_w_b, T_b_c, tags = _scene(rng)
    data = replace(
        _data(CAM_RADTAN, T_w_b, T_b_c, tags, (False, True, True), True, rng),
        time_offset=TimeOffsetTerm(D(0), V(0), np.array([0.5, 1.0, -0.3])),
    )
    v = _values(T_w_b, T_b_c, tags, [0.3, 0.2, -0.6], 0.002)
    k = 1.5
    raw_f, hub_f = (make_tag_corner_factor(data, sigma_px=0.5, huber_k=h) for h in (1e12, k))
    raw = raw_f.unwhitenedError(v).reshape(-1, 2)
    e = np.linalg.norm(raw, axis=1)
    assert np.any(e > k) and np.any(e < k)
    rho = np.where(e <= k, 0.5 * e**2, k * e - 0.5 * k**2)
    assert hub_f.error(v) == pytest.approx(float(rho.sum()), rel=1e-12)
    A_raw, _ = raw_f.linearize(v).jacobian()
    A_hub, _ = hub_f.linearize(v).jacobian()
    sqrt_w = np.repeat(np.sqrt(np.minimum(1.0, k / e)), 2)
    np.testing.assert_allclose(A_hub, A_raw * sqrt_w[:, None], rtol=1e-12)


def test_exposure_pose_is_the_pose_at_t_plus_t_d_for_constant_twist() -> None:
    """With a constant body twist the first-order model is exact: T(t + t_d) = T(t) Exp(t_d w)."""
    omega_b, v_b = np.array([0.3, -0.2, 1.0]), np.array([0.5, 0.1, -0.2])
    T0 = se3_exp(np.r_[0.1, 0.2, 0.3, 1.0, 2.0, 0.5])
    data = replace(
        _data(CAM_RADTAN, T0, np.eye(4), _scene(np.random.default_rng(1))[2], (False,) * 3, False,
              np.random.default_rng(2)),
        time_offset=TimeOffsetTerm(D(0), V(0), omega_b),
    )
    v = gtsam.Values()
    v.insert(X(0), gtsam.Pose3(T0))
    v.insert(V(0), T0[:3, :3] @ v_b)
    v.insert(D(0), np.array([0.02]))
    np.testing.assert_allclose(exposure_pose(data, v), T0 @ se3_exp(0.02 * np.r_[omega_b, v_b]), atol=1e-12)


def test_time_offset_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="time_offset_sigma_s"):
        EstimatorConfig(time_offset_sigma_s=0.0)
    with pytest.raises(ConfigError, match=r"time_offset_s must be a number in -1\.\.1"):
        EstimatorConfig(time_offset_s=2.0)
    with pytest.raises(ConfigError, match="estimate_time_offset must be true or false"):
        EstimatorConfig(estimate_time_offset=1)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def rec() -> Recording:
    scen = load_scenario("default")
    scen = replace(scen, cameras=tuple(replace(c, time_offset_s=TRUE_OFFSET_S) for c in scen.cameras))
    return generate(scen, seed=3, duration_s=6.0)


def test_estimate_time_offset_needs_an_imu(rec: Recording) -> None:
    with pytest.raises(EstimatorError, match="estimate_time_offset needs an IMU"):
        MovingHorizonEstimator(
            SensorRig(None, rec.rig.cameras), rec.tag_map, EstimatorConfig(estimate_time_offset=True)
        )


def _ate(states, rec: Recording) -> float:  # type: ignore[no-untyped-def]
    return float(np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)))


def test_simulated_offset_converges_and_lowers_the_ate(rec: Recording) -> None:
    """5 ms true offset, estimate started at 0: the MHE's estimate converges to the truth and the
    ATE drops clearly below that of a run that ignores the offset; the full batch agrees.
    Measured (seed 3, 6 s): t_d 4.90 +- 0.06 ms (batch 4.90 ms); ATE 0.56 mm with, 2.43 mm
    without, batch 0.55 mm."""
    frames = frames_from(rec.tag_detections)
    cfg_off = EstimatorConfig(pixel_sigma_px=SIGMA)
    cfg_on = EstimatorConfig(pixel_sigma_px=SIGMA, estimate_time_offset=True)
    states_off, _ = run_mhe(MovingHorizonEstimator(rec.rig, rec.tag_map, cfg_off), rec.imu, frames)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg_on)
    states_on, _ = run_mhe(est, rec.imu, frames)
    ate_off, ate_on = _ate(states_off, rec), _ate(states_on, rec)
    td = est.static_parameters().time_offset_s
    sigma = float(np.sqrt(est.covariance_static()["time_offset"][0, 0]))
    batch = run_full_batch(rec.rig, rec.tag_map, rec.imu, frames, cfg_on)
    print(f"t_d {td['cam0'] * 1e3:.3f} ms +- {sigma * 1e3:.3f} (true {TRUE_OFFSET_S * 1e3} ms, batch "
          f"{batch.static.time_offset_s['cam0'] * 1e3:.3f}), ATE on {ate_on * 1e3:.3f} mm, off "
          f"{ate_off * 1e3:.3f} mm, batch {_ate(batch.states, rec) * 1e3:.3f} mm")
    assert set(td) == {"cam0"}
    assert td["cam0"] == pytest.approx(TRUE_OFFSET_S, abs=3e-4)
    assert 1e-5 < sigma < 3e-4
    assert ate_on < 0.6 * ate_off
    assert len(states_on) == len(states_off)
    assert batch.static.time_offset_s["cam0"] == pytest.approx(TRUE_OFFSET_S, abs=3e-4)
    assert _ate(batch.states, rec) < 0.6 * ate_off


def test_run_outputs_write_the_estimated_offset(tmp_path: Path) -> None:
    """calibration.yaml gets timeshift_cam_imu = calibrated shift + estimate; summary.json the
    estimate itself."""
    cam = CAM_RADTAN
    rig = SensorRig(None, (CameraCalibration("cam0", cam, np.eye(4)),
                           CameraCalibration("cam1", cam, np.eye(4), timeshift_ns=-1234)))
    static = StaticParameters({"cam0": np.eye(4), "cam1": np.eye(4)}, {}, None, np.zeros(3), (),
                              {"cam0": 0.0049, "cam1": 0.0049})
    with RunOutputs(tmp_path, rig) as out:
        out.write_static(static)
    cams = read_kalibr_camchain(tmp_path / "calibration.yaml")
    assert [c.timeshift_ns for c in cams] == [4_900_000, 4_900_000 - 1234]
    assert static_to_json(static)["time_offset_s"] == {"cam0": 0.0049, "cam1": 0.0049}
    with RunOutputs(tmp_path / "off", rig) as out:  # not estimated: the calibration as it was
        out.write_static(replace(static, time_offset_s={}))
    assert [c.timeshift_ns for c in read_kalibr_camchain(tmp_path / "off" / "calibration.yaml")] == [0, -1234]
