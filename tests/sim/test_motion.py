"""Continuous-time motion: analytic derivatives against numeric ones."""

from __future__ import annotations

import numpy as np

from tagvio.geometry.lie import so3_exp, so3_log
from tagvio.sim.motion import Envelope, Motion, Sinusoid, SmoothSignal


def _motion(static: float = 0.5) -> Motion:
    def sig(base: float, *terms: tuple[float, float, float]) -> SmoothSignal:
        return SmoothSignal(base, 0.05, tuple(Sinusoid(*t) for t in terms))

    R_b_c = so3_exp(np.array([0.3, -1.2, 0.4]))
    return Motion(
        position=(
            sig(0.1, (0.5, 0.2, 0.0), (0.05, 1.3, 1.0)),
            sig(-0.3, (0.3, 0.4, 2.0)),
            sig(1.2, (0.1, 0.9, 0.3)),
        ),
        yaw=sig(1.0, (0.6, 0.3, 0.0)),
        pitch=sig(0.2, (0.4, 0.5, 1.0)),
        roll=sig(-0.1, (0.3, 0.7, 0.2)),
        envelope=Envelope(static, 1.0),
        R_b_c=R_b_c,
    )


def test_velocity_acceleration_and_angular_velocity_are_exact_derivatives() -> None:
    m = _motion()
    t = np.linspace(0.0, 6.0, 61)
    h = 1e-5
    s, sp, sm = m.evaluate(t), m.evaluate(t + h), m.evaluate(t - h)
    np.testing.assert_allclose(s.v_w_b, (sp.p_w_b - sm.p_w_b) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(s.a_w_b, (sp.v_w_b - sm.v_w_b) / (2 * h), atol=1e-7)
    # omega_b = vee(R^T dR/dt): central difference of Log(R(t-h)^T R(t+h)) / 2h.
    omega_num = so3_log(np.swapaxes(sm.R_w_b, 1, 2) @ sp.R_w_b) / (2 * h)
    np.testing.assert_allclose(s.omega_b, omega_num, atol=1e-8)
    assert np.abs(s.omega_b).max() > 0.3 and np.abs(s.a_w_b).max() > 0.5  # it really moves


def test_standing_still_then_smooth_start() -> None:
    m = _motion(static=2.0)
    s = m.evaluate(np.linspace(0.0, 2.0, 50))
    assert np.all(s.v_w_b == 0) and np.all(s.a_w_b == 0) and np.all(s.omega_b == 0)
    assert np.ptp(s.p_w_b, axis=0).max() == 0
    # Acceleration is continuous through the start of the ramp (C3 envelope).
    a = m.evaluate(np.array([2.0, 2.0 + 1e-4])).a_w_b
    assert np.abs(a[1] - a[0]).max() < 1e-4


def test_view_angles_steer_the_reference_camera() -> None:
    # yaw 90 deg, no pitch/roll: the optical axis (camera z) points along world +y, camera x (right) along +x.
    z = SmoothSignal()
    R_b_c = so3_exp(np.array([0.1, 0.2, 0.3]))
    m = Motion((z, z, z), SmoothSignal(np.pi / 2), z, z, Envelope(), R_b_c)
    R_w_c = m.evaluate(np.array([0.0])).R_w_b[0] @ R_b_c
    np.testing.assert_allclose(R_w_c[:, 2], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(R_w_c[:, 0], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(R_w_c[:, 1], [0, 0, -1], atol=1e-12)
    # Positive pitch looks down.
    m2 = Motion((z, z, z), z, SmoothSignal(0.3), z, Envelope(), R_b_c)
    assert (m2.evaluate(np.array([0.0])).R_w_b[0] @ R_b_c)[2, 2] < 0
