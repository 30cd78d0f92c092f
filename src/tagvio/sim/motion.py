"""Continuous-time body motion with exact derivatives (the simulator's ground truth).

The body (IMU) frame ``b`` moves in a gravity-aligned world ``w`` (z up). Its position and the
orientation of a *viewing frame* ``v`` (x forward along the reference camera's optical axis, y left,
z up at zero roll) are smooth analytic functions of time:

- position ``p_w_b(t) = center + s(t) * sum_k A_k sin(2 pi f_k tau + phi_k)`` per axis,
- Euler angles ``yaw, pitch, roll`` (ZYX: ``R_w_v = Rz(yaw) Ry(pitch) Rx(roll)``, pitch positive
  tilts the view down) each ``base + s(t) * (rate * tau + sum_k A_k sin(...))``,

with ``tau = t - t_start`` and ``s(t)`` a C3 smootherstep envelope from 0 (standing still until
``t_start``) to 1 (after ``t_start + ramp``). Velocity, acceleration and the body angular velocity
are evaluated analytically (product rule, Euler-rate kinematics), so the simulated IMU is exactly
consistent with the poses. ``R_w_b = R_w_v R_v_c R_c_b`` where ``c`` is the optical frame of the
reference camera (x right, y down, z forward) and ``R_c_b`` its extrinsic rotation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = ["R_V_C", "Envelope", "Motion", "MotionSample", "Sinusoid", "SmoothSignal"]

# Optical frame c (x right, y down, z forward) expressed in the viewing frame v (x fwd, y left, z up).
R_V_C = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


@dataclass(frozen=True)
class Sinusoid:
    """``amplitude * sin(2 pi frequency_hz * tau + phase_rad)`` (units of the signal)."""

    amplitude: float
    frequency_hz: float
    phase_rad: float = 0.0


@dataclass(frozen=True)
class Envelope:
    """C3 smootherstep from 0 at ``t_start_s`` to 1 at ``t_start_s + ramp_s`` (seconds from start)."""

    t_start_s: float = 0.0
    ramp_s: float = 0.0

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Value, first and second time derivative of the envelope at times ``t`` (s)."""
        if self.ramp_s <= 0.0:
            s = (t >= self.t_start_s).astype(np.float64)
            z = np.zeros_like(t)
            return s, z, z
        x = np.clip((t - self.t_start_s) / self.ramp_s, 0.0, 1.0)
        inside = (x > 0.0) & (x < 1.0)
        s = x**4 * (35.0 - 84.0 * x + 70.0 * x**2 - 20.0 * x**3)
        ds = 140.0 * x**3 * (1.0 - x) ** 3 / self.ramp_s
        dds = 420.0 * x**2 * (1.0 - x) ** 2 * (1.0 - 2.0 * x) / self.ramp_s**2
        return s, np.where(inside, ds, 0.0), np.where(inside, dds, 0.0)


@dataclass(frozen=True)
class SmoothSignal:
    """A scalar ``base + s(t) * g(tau)`` with ``g(tau) = rate * tau + sum of sinusoids``."""

    base: float = 0.0
    rate: float = 0.0
    terms: tuple[Sinusoid, ...] = ()

    def evaluate(self, t: FloatArray, env: Envelope) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Value, first and second derivative at times ``t`` (s since the recording start)."""
        tau = t - env.t_start_s
        g = self.rate * tau
        dg = np.full_like(t, self.rate)
        ddg = np.zeros_like(t)
        for term in self.terms:
            w = 2.0 * np.pi * term.frequency_hz
            arg = w * tau + term.phase_rad
            sn, cs = np.sin(arg), np.cos(arg)
            g = g + term.amplitude * sn
            dg = dg + term.amplitude * w * cs
            ddg = ddg - term.amplitude * w * w * sn
        s, ds, dds = env.evaluate(t)
        return (
            self.base + s * g,
            ds * g + s * dg,
            dds * g + 2.0 * ds * dg + s * ddg,
        )


@dataclass(frozen=True)
class MotionSample:
    """Body states at N times: pose, velocity and acceleration in w, angular velocity in b."""

    R_w_b: FloatArray  # (N, 3, 3)
    p_w_b: FloatArray  # (N, 3) m
    v_w_b: FloatArray  # (N, 3) m/s
    a_w_b: FloatArray  # (N, 3) m/s^2, kinematic acceleration (gravity not included)
    omega_b: FloatArray  # (N, 3) rad/s, angular velocity of b relative to w, in b

    def T_w_b(self) -> FloatArray:
        """Poses (N, 4, 4)."""
        n = self.R_w_b.shape[0]
        T = np.zeros((n, 4, 4))
        T[:, :3, :3] = self.R_w_b
        T[:, :3, 3] = self.p_w_b
        T[:, 3, 3] = 1.0
        return T


def _rz(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def _ry(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2], R[..., 1, 1] = c, s, -s, c, 1.0
    return R


def _rx(a: FloatArray) -> FloatArray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((*a.shape, 3, 3))
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2], R[..., 0, 0] = c, -s, s, c, 1.0
    return R


@dataclass(frozen=True)
class Motion:
    """The body trajectory: position signals (x, y, z) and view angles (yaw, pitch, roll, rad).

    ``R_b_c`` is the rotation of the reference camera in the body frame (from its T_b_c), so that the
    view angles steer that camera's optical axis.
    """

    position: tuple[SmoothSignal, SmoothSignal, SmoothSignal]
    yaw: SmoothSignal
    pitch: SmoothSignal
    roll: SmoothSignal
    envelope: Envelope
    R_b_c: FloatArray

    def evaluate(self, t_s: FloatArray) -> MotionSample:
        """Exact states at times ``t_s`` (N,) in seconds since the recording start."""
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        p = np.empty((t.size, 3))
        v = np.empty((t.size, 3))
        a = np.empty((t.size, 3))
        for k, sig in enumerate(self.position):
            p[:, k], v[:, k], a[:, k] = sig.evaluate(t, self.envelope)
        psi, dpsi, _ = self.yaw.evaluate(t, self.envelope)
        th, dth, _ = self.pitch.evaluate(t, self.envelope)
        ph, dph, _ = self.roll.evaluate(t, self.envelope)
        R_w_v = _rz(psi) @ _ry(th) @ _rx(ph)
        # ZYX Euler kinematics: angular velocity of v in v.
        omega_v = np.stack(
            [
                dph - dpsi * np.sin(th),
                dth * np.cos(ph) + dpsi * np.sin(ph) * np.cos(th),
                -dth * np.sin(ph) + dpsi * np.cos(ph) * np.cos(th),
            ],
            axis=-1,
        )
        R_v_b = R_V_C @ self.R_b_c.T
        R_w_b = R_w_v @ R_v_b
        omega_b = omega_v @ R_v_b  # R_b_v @ omega_v, row-wise
        return MotionSample(R_w_b=R_w_b, p_w_b=p, v_w_b=v, a_w_b=a, omega_b=omega_b)
