"""The start (:class:`~tagvio.estimator.initializer.Initializer`) returns an
:class:`~tagvio.estimator.initializer.InitialState` and changes nothing: no tag created, no variable
inserted, until the estimator installs it; installed, it is the estimator's first state."""

from __future__ import annotations

from collections import Counter

import gtsam
import numpy as np
import pytest

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator
from tagvio.estimator.imu import ImuBuffer, preintegration_params
from tagvio.estimator.initializer import GRAVITY_PRIOR_SIGMA, STILL_VELOCITY_SIGMA, Initializer
from tagvio.estimator.keys import GRAVITY, B, V, X
from tagvio.estimator.statics import StaticRegistry
from tagvio.io.records import ImuSample
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from

SIGMA = 0.3


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=1.5)


def _imu(rec: Recording, t_end_ns: int) -> ImuBuffer:
    buf = ImuBuffer()
    for k in np.flatnonzero(rec.imu.t_ns <= t_end_ns):
        buf.add(ImuSample(int(rec.imu.t_ns[k]), rec.imu.gyro[k], rec.imu.accel[k]))
    return buf


def test_a_start_without_tag_map_returns_the_anchor_tag_and_creates_nothing(rec: Recording) -> None:
    sizes = {int(t.tag_id): float(t.size) for t in rec.tag_map.tags}
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=False, tag_size_m=0.2, tag_sizes_m=sizes)
    statics = StaticRegistry(rec.rig, None, cfg)
    init = Initializer(cfg, rec.rig, ImuBuffer(), None, use_imu=False, estimate_gravity=False, g_mag=9.81)
    frame = frames_from(rec.tag_detections)[0]
    state, why = init.attempt(frame, statics, 7, Counter())
    assert state is not None and why == ""
    assert statics.variable_tags == {} and statics.take_pending()[0].size() == 0  # nothing created
    assert (state.index, state.t_ns, state.how) == (7, frame.t_ns, "pose")
    assert list(state.values.keys()) == [X(7)] and len(state.priors) == 1  # the gauge prior on the pose
    np.testing.assert_array_equal(state.T_w_b, np.eye(4))  # without a map the first pose is the world
    assert state.anchor_tag is not None and state.seed is None
    tag, size, T_w_t = state.anchor_tag
    assert size == pytest.approx(sizes[tag[1]])
    # the anchor tag's pose is the inverse of the camera-to-tag PnP: within 5 cm of the truth
    # (the truth's body pose as the world)
    T_w_b_true = rec.pose_at(np.array([frame.t_ns]))[0]
    T_m_t = next(t.T_m_t for t in rec.tag_map.tags if (t.family, t.tag_id) == tag)
    T_true = np.linalg.inv(T_w_b_true) @ T_m_t
    assert np.linalg.norm(T_w_t[:3, 3] - T_true[:3, 3]) < 0.05

    # installed by the estimator: the same start, the anchor tag now a variable
    est = MovingHorizonEstimator(rec.rig, None, cfg)
    assert est.add_frame(frame).status == "ok: initialized"
    assert tag in est.statics.variable_tags


def test_a_still_start_with_imu_and_tag_map_gives_values_and_priors(rec: Recording) -> None:
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA)
    statics = StaticRegistry(rec.rig, rec.tag_map, cfg)
    assert rec.rig.imu is not None
    params = preintegration_params(rec.rig.imu, cfg.integration_sigma)
    frames = frames_from(rec.tag_detections)
    frame = frames[5]  # the default sweep starts still
    init = Initializer(cfg, rec.rig, _imu(rec, frame.t_ns), params, use_imu=True, estimate_gravity=True,
                       g_mag=float(rec.rig.imu.gravity_magnitude))
    state, why = init.attempt(frame, statics, 0, Counter())
    assert state is not None, why
    assert state.how == "still" and state.anchor_tag is None
    assert sorted(state.values.keys()) == sorted([X(0), V(0), B(0), GRAVITY])
    np.testing.assert_array_equal(state.values.atVector(V(0)), np.zeros(3))
    kinds = [type(f).__name__ for f in state.priors]
    # velocity, biases, gravity; no pose prior: the map fixes the gauge
    assert kinds == ["PriorFactorVector", "PriorFactorConstantBias", "PriorFactorUnit3"]
    v_sigma = state.priors[0].noiseModel().sigmas()
    g_sigma = state.priors[2].noiseModel().sigmas()
    np.testing.assert_allclose(v_sigma, [STILL_VELOCITY_SIGMA] * 3)
    np.testing.assert_allclose(g_sigma, [GRAVITY_PRIOR_SIGMA] * 2)
    # gravity from the still IMU, in the map (z up in the default scene): within 1 deg of -z
    g = np.asarray(state.values.atUnit3(GRAVITY).point3()).reshape(3)
    assert np.degrees(np.arccos(np.clip(-g[2], -1, 1))) < 1.0
    assert state.g_init is not None
    np.testing.assert_allclose(state.g_init, g * rec.rig.imu.gravity_magnitude)
    # the pose: PnP on the map's tags, within 1 cm of the truth
    T_true = rec.pose_at(np.array([frame.t_ns]))[0]
    assert np.linalg.norm(state.T_w_b[:3, 3] - T_true[:3, 3]) < 0.01
    assert isinstance(state.values.atPose3(X(0)), gtsam.Pose3)
