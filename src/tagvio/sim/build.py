"""Shared construction steps: the motion of a scenario and its sample times."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from tagvio.sim.motion import Envelope, Motion
from tagvio.sim.spec import Scenario

__all__ = ["frame_times_ns", "imu_times_ns", "make_motion", "seconds"]


def make_motion(scenario: Scenario) -> Motion:
    """The body motion; the view angles steer the first camera's optical axis."""
    tr = scenario.trajectory
    return Motion(
        position=(tr.x, tr.y, tr.z),
        yaw=tr.yaw,
        pitch=tr.pitch,
        roll=tr.roll,
        envelope=Envelope(tr.static_s, tr.ramp_s),
        R_b_c=scenario.cameras[0].T_b_c[:3, :3],
    )


def imu_times_ns(scenario: Scenario, duration_s: float | None = None) -> NDArray[np.int64]:
    """IMU sample times: ``start + k * round(1e9 / rate)`` for k = 0 .. within the duration."""
    d = scenario.duration_s if duration_s is None else duration_s
    dt = round(1e9 / scenario.imu.rate_hz)
    n = int(np.floor(d * 1e9 / dt + 1e-9)) + 1
    return scenario.start_time_ns + dt * np.arange(n, dtype=np.int64)


def frame_times_ns(scenario: Scenario, rate_hz: float, duration_s: float | None = None) -> NDArray[np.int64]:
    """Frame times ``start + round(j * 1e9 / rate)`` within the duration (the first frame at the start)."""
    d = scenario.duration_s if duration_s is None else duration_s
    n = int(np.floor(d * rate_hz + 1e-9)) + 1
    return scenario.start_time_ns + np.rint(np.arange(n) * (1e9 / rate_hz)).astype(np.int64)


def seconds(scenario: Scenario, t_ns: NDArray[np.int64]) -> NDArray[np.float64]:
    """Seconds since the scenario start (float64, exact to ~1e-16 s relative)."""
    return (np.asarray(t_ns, dtype=np.int64) - scenario.start_time_ns).astype(np.float64) * 1e-9
