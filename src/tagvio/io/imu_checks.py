"""Physically possible IMU samples: :class:`ImuLimits`, shared by the EuRoC and the bag readers.

A sample with a non-finite value, or an angular rate or specific force beyond what any IMU a robot
carries can measure (a bit flip, a corrupted file, random bytes in a bag decoding to -1.26e302),
would reach the IMU preintegration and end in a linear-algebra failure far from its cause. The
readers find such samples when they read them: by default (``on_invalid="error"``) the error names
the file and line (or topic and stamp) and the value; with ``on_invalid="drop"`` they are dropped
and counted. The limits are per axis: 100 rad/s (5,700 deg/s; MEMS gyros saturate at 35 rad/s at
most) and 1,000 m/s^2 (100 g; accelerometers saturate at 16-200 g, shocks of a dropped robot
included).

The run configuration's keys (docs/config.md): ``source.max_gyro_rad_s``, ``source.max_accel_m_s2``,
``source.on_invalid_imu``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import DatasetError

__all__ = ["IMU_INVALID_POLICIES", "INVALID_IMU_HINT", "ImuLimits"]

IMU_INVALID_POLICIES: tuple[str, ...] = ("error", "drop")

#: What a user of ``tagvio run`` does about an invalid IMU sample (run configuration keys).
INVALID_IMU_HINT = ("set source.on_invalid_imu: drop in the run configuration (--config) to drop and "
                    "count such samples (source.max_gyro_rad_s and source.max_accel_m_s2 set the limits)")


@dataclass(frozen=True)
class ImuLimits:
    """Largest plausible magnitude per axis of the angular rate (rad/s) and the specific force
    (m/s^2); what a reader does with a sample beyond them or non-finite (``"error"``, ``"drop"``)."""

    max_gyro_rad_s: float = 100.0
    max_accel_m_s2: float = 1000.0
    on_invalid: str = "error"

    def __post_init__(self) -> None:
        for name in ("max_gyro_rad_s", "max_accel_m_s2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0):
                raise DatasetError(f"IMU limit source.{name} must be a positive number, got {v!r}")
        if self.on_invalid not in IMU_INVALID_POLICIES:
            raise DatasetError(f"source.on_invalid_imu {self.on_invalid!r} is not one of: "
                               f"{', '.join(IMU_INVALID_POLICIES)}")

    def invalid(self, gyro: NDArray[np.float64], accel: NDArray[np.float64]) -> NDArray[np.bool_]:
        """(N,) True where a sample (rows of ``gyro``, ``accel`` (N, 3)) is non-finite or beyond."""
        g = np.asarray(gyro, dtype=np.float64).reshape(-1, 3)
        a = np.asarray(accel, dtype=np.float64).reshape(-1, 3)
        with np.errstate(invalid="ignore"):
            ok = ((np.abs(g) <= self.max_gyro_rad_s).all(axis=1)
                  & (np.abs(a) <= self.max_accel_m_s2).all(axis=1))
        return np.asarray(~ok, dtype=bool)  # NaN compares False: invalid

    def why(self, gyro: NDArray[np.float64], accel: NDArray[np.float64], names: tuple[str, ...] = (
            "gyro x", "gyro y", "gyro z", "accel x", "accel y", "accel z")) -> str:
        """What is wrong with one sample (its first offending axis), for a message."""
        v = np.concatenate([np.asarray(gyro, dtype=np.float64).reshape(3),
                            np.asarray(accel, dtype=np.float64).reshape(3)])
        for j, x in enumerate(v):
            limit, unit = (self.max_gyro_rad_s, "rad/s") if j < 3 else (self.max_accel_m_s2, "m/s^2")
            if not math.isfinite(x):
                return f"{names[j]} is {x} (not a number a sensor measures)"
            if abs(x) > limit:
                return (f"{names[j]} = {x:.6g} {unit} is beyond the physically possible range "
                        f"+-{limit:g} {unit}")
        return "the sample is valid"  # pragma: no cover - called for invalid samples only
