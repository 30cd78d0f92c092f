"""IMU process model: preintegration parameters from the calibration, exact integration between
frame times, prediction, and the gtsam factors.

Noise model. :class:`~tagvio.io.calibration.ImuCalibration` holds continuous-time densities
(Kalibr/EuRoC units). gtsam's ``PreintegrationCombinedParams`` takes exactly those squared as
"covariances" (it divides the white-noise densities by ``dt`` and multiplies the random-walk
densities by ``dt`` per integration step), so no discretization happens here.

Integration. Between two frame times ``t0 < t1`` the samples are treated as a piecewise-linear
signal (linear interpolation between samples); every sub-interval between consecutive break points
(``t0``, the sample times strictly inside, ``t1``) is integrated with the signal's mean over it. A
sample straddling a frame time is thereby split exactly, and a frame time between two samples is
handled by interpolation. Past the newest sample (the newest frame of a live stream arrives before
the next IMU sample), the newest sample is held. Samples are taken as instantaneous values of the
rates at their time stamps (as Kalibr, VINS and OpenVINS take them, and as the simulator writes them).

gtsam's step (forward Euler) rotates the specific force by the rotation at the step's start; each
sub-interval's accelerometer value is therefore pre-rotated by half the step's rotation
(:meth:`ImuInterval.accel_at_mid_rotation`), which removes an error of first order in the sample
interval (0.89 mm/s of velocity delta per 50 ms at 200 Hz on the calibration sweep, now 0.0076).
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.geometry.lie import so3_exp
from tagvio.io.calibration import ImuCalibration
from tagvio.io.records import ImuData, ImuSample

__all__ = [
    "ImuBuffer",
    "ImuInterval",
    "imu_gap_reason",
    "imu_missing",
    "imu_through",
    "make_imu_factor",
    "predict",
    "preintegration_params",
]

FloatArray = NDArray[np.float64]


def imu_through(t_ns: NDArray[np.int64], k: int, frame_t_ns: int) -> int:
    """The end (exclusive) of the samples of ``t_ns[k:]`` to feed before the frame at
    ``frame_t_ns``: every sample up to it and the first one after it. The interval ending at the
    frame interpolates the signal between the samples around it; without the later one its last
    piece would hold the earlier sample's value, an error of first order in the sample interval
    (on the simulator's calibration sweep with frames 2 ms into a 5 ms sample interval: T_b_c
    0.65 mm / 0.010 deg off on exact data). :class:`~tagvio.pipeline.frames.FrameAssembler` feeds
    a stream so."""
    j = int(np.searchsorted(t_ns, frame_t_ns, side="left"))  # the first sample at or after the frame
    return max(k, min(j + 1, int(t_ns.shape[0])))


def preintegration_params(
    imu: ImuCalibration, integration_sigma: float = 1e-4
) -> gtsam.PreintegrationCombinedParams:
    """gtsam preintegration parameters for ``imu`` (gravity ``[0, 0, -g]``; the gravity-direction
    factor ignores it). ``T_b_s`` other than the identity becomes gtsam's ``body_P_sensor``."""
    for name in ("gyro_noise_density", "gyro_random_walk", "accel_noise_density", "accel_random_walk"):
        v = float(getattr(imu, name))
        if not np.isfinite(v) or v <= 0.0:
            raise EstimatorError(
                f"IMU calibration: {name} must be a positive density, got {v}; fix the IMU's yaml file"
            )
    p = gtsam.PreintegrationCombinedParams(np.array([0.0, 0.0, -float(imu.gravity_magnitude)]))
    p.setGyroscopeCovariance(np.eye(3) * imu.gyro_noise_density**2)
    p.setAccelerometerCovariance(np.eye(3) * imu.accel_noise_density**2)
    p.setBiasOmegaCovariance(np.eye(3) * imu.gyro_random_walk**2)
    p.setBiasAccCovariance(np.eye(3) * imu.accel_random_walk**2)
    p.setIntegrationCovariance(np.eye(3) * integration_sigma**2)
    T_b_s = np.asarray(imu.T_b_s, dtype=np.float64)
    if not np.allclose(T_b_s, np.eye(4), atol=1e-12):
        p.setBodyPSensor(gtsam.Pose3(T_b_s))
    return p


@dataclass(frozen=True)
class ImuInterval:
    """The IMU signal integrated over ``[t0_ns, t1_ns]``: sub-interval lengths ``dt`` (K,) s and
    mean rates ``gyro``/``accel`` (K, 3); ``max_gap_s`` the longest hole without samples."""

    t0_ns: int
    t1_ns: int
    dt: FloatArray
    gyro: FloatArray
    accel: FloatArray
    max_gap_s: float

    def integrate(
        self, params: gtsam.PreintegrationCombinedParams, bias: gtsam.imuBias.ConstantBias
    ) -> gtsam.PreintegratedCombinedMeasurements:
        pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
        accel = self.accel_at_mid_rotation(bias)
        for k in range(self.dt.shape[0]):
            if self.dt[k] > 0.0:
                pim.integrateMeasurement(accel[k], self.gyro[k], float(self.dt[k]))
        return pim

    def accel_at_mid_rotation(self, bias: gtsam.imuBias.ConstantBias) -> FloatArray:
        """The accelerometer values (K, 3) to hand gtsam so that each sub-interval's specific force
        is rotated by the body's rotation at the sub-interval's middle.

        gtsam integrates a step with the rotation at its start (forward Euler: ``dv += R_k a dt``),
        while the mean specific force over the step belongs to its middle; the body turns by
        ``omega dt / 2`` in between, so the velocity delta is off by ``R_k (omega x a) dt^2 / 2``
        per step, an error of first order in the sample interval that biases the camera-IMU
        extrinsics (docs/estimator.md, "IMU discretization"). Handing gtsam
        ``Exp(omega dt / 2) (a - b_a) + b_a`` (bias-corrected rates of the integration bias) makes
        ``R_k Exp(omega dt / 2) (a - b_a)`` the rotated specific force: midpoint accuracy, second
        order in dt. The bias Jacobians gtsam keeps differ from the exact ones by that half-step
        rotation (a few mrad), which only matters to the first-order bias correction."""
        ba = np.asarray(bias.accelerometer(), dtype=np.float64).reshape(3)
        bg = np.asarray(bias.gyroscope(), dtype=np.float64).reshape(3)
        if self.dt.shape[0] == 0:
            return self.accel.copy()
        R_half = so3_exp(0.5 * (self.gyro - bg) * self.dt[:, None])
        return np.asarray(np.einsum("kij,kj->ki", R_half, self.accel - ba) + ba)


class ImuBuffer:
    """Time-ordered IMU samples with interval extraction; old samples are dropped on request."""

    def __init__(self) -> None:
        self._t: list[int] = []
        self._g: list[FloatArray] = []
        self._a: list[FloatArray] = []
        # the last interval asked for (the estimator asks for each twice: gap check, then the
        # preintegration); any change of the samples forgets it
        self._last: tuple[int, int, ImuInterval | None] | None = None

    def __len__(self) -> int:
        return len(self._t)

    def add(self, s: ImuSample) -> bool:
        """Append a sample; returns False (and ignores it) when it is out of order or not finite."""
        g = np.asarray(s.gyro, dtype=np.float64).reshape(3)
        a = np.asarray(s.accel, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            return False
        if self._t and int(s.t_ns) <= self._t[-1]:
            return False
        self._t.append(int(s.t_ns))
        self._g.append(g)
        self._a.append(a)
        self._last = None
        return True

    def add_data(self, imu: ImuData) -> int:
        """Append a whole series; returns the number of rejected samples."""
        bad = 0
        for s in imu.samples():
            bad += 0 if self.add(s) else 1
        return bad

    @property
    def t_first_ns(self) -> int | None:
        return self._t[0] if self._t else None

    @property
    def t_last_ns(self) -> int | None:
        return self._t[-1] if self._t else None

    def drop_before(self, t_ns: int) -> None:
        """Forget samples older than the one at or before ``t_ns`` (keep one for interpolation)."""
        i = int(np.searchsorted(np.asarray(self._t, dtype=np.int64), t_ns, side="right")) - 1
        if i > 0:
            del self._t[:i], self._g[:i], self._a[:i]
            self._last = None

    def window(self, t0_ns: int, t1_ns: int) -> tuple[NDArray[np.int64], FloatArray, FloatArray]:
        """Samples with ``t0 <= t <= t1`` as arrays (times, gyro, accel)."""
        t = np.asarray(self._t, dtype=np.int64)
        i0 = int(np.searchsorted(t, t0_ns, side="left"))
        i1 = int(np.searchsorted(t, t1_ns, side="right"))
        return t[i0:i1], np.asarray(self._g[i0:i1]).reshape(-1, 3), np.asarray(self._a[i0:i1]).reshape(-1, 3)

    def around(self, t_ns: int) -> tuple[int | None, int | None]:
        """The stamps of the last sample at or before ``t_ns`` and the first at or after it."""
        t = self._t
        k = bisect.bisect_left(t, t_ns)  # per frame: no array of the buffer
        after = t[k] if k < len(t) else None
        if after is not None and after == t_ns:
            return after, after
        return (t[k - 1] if k > 0 else None), after

    def gyro_at(self, t_ns: int) -> FloatArray | None:
        """The gyroscope signal (3,) at ``t_ns``: linear between samples, the end sample held
        beyond the ends; None without samples."""
        if not self._t:
            return None
        t = np.asarray(self._t, dtype=np.int64)
        k = int(np.searchsorted(t, t_ns, side="left"))
        if k == 0:
            return self._g[0].copy()
        if k >= t.shape[0]:
            return self._g[-1].copy()
        a = float(t_ns - t[k - 1]) / float(t[k] - t[k - 1])
        return np.asarray((1.0 - a) * self._g[k - 1] + a * self._g[k])

    def interval(self, t0_ns: int, t1_ns: int) -> ImuInterval | None:
        """The signal over ``[t0, t1]`` (None without samples); check ``max_gap_s`` for holes."""
        if self._last is not None and self._last[:2] == (t0_ns, t1_ns):
            return self._last[2]
        iv = self._interval(t0_ns, t1_ns)
        self._last = (t0_ns, t1_ns, iv)
        return iv

    def _interval(self, t0_ns: int, t1_ns: int) -> ImuInterval | None:
        if t1_ns <= t0_ns or not self._t:
            return None
        t = np.asarray(self._t, dtype=np.int64)
        lo = max(int(np.searchsorted(t, t0_ns, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(t, t1_ns, side="left")) + 1, t.shape[0])
        ts = t[lo:hi]
        if ts.shape[0] == 0:
            return None
        g = np.asarray(self._g[lo:hi])
        a = np.asarray(self._a[lo:hi])
        inner = ts[(ts > t0_ns) & (ts < t1_ns)]
        brk = np.concatenate([[t0_ns], inner, [t1_ns]]).astype(np.int64)
        # the longest stretch of [t0, t1] without samples: between consecutive samples, before the
        # first and after the last one
        max_gap = max(int(ts[0]) - t0_ns, t1_ns - int(ts[-1]), 0)
        if ts.shape[0] >= 2:
            max_gap = max(max_gap, int(np.diff(ts).max()))
        tf = (ts - ts[0]).astype(np.float64)
        bf = (brk - ts[0]).astype(np.float64)
        gi = np.stack([np.interp(bf, tf, g[:, k]) for k in range(3)], axis=-1)
        ai = np.stack([np.interp(bf, tf, a[:, k]) for k in range(3)], axis=-1)
        dt = np.diff(brk).astype(np.float64) * 1e-9
        return ImuInterval(
            int(t0_ns), int(t1_ns), dt, 0.5 * (gi[1:] + gi[:-1]), 0.5 * (ai[1:] + ai[:-1]), max_gap * 1e-9
        )


def predict(
    T_w_b: FloatArray, v_w_b: FloatArray, pim: gtsam.PreintegratedCombinedMeasurements, gravity_w: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Propagate pose and velocity over the preintegrated interval with gravity ``gravity_w``
    (bias as used for the integration): ``R1 = R0 dR``, ``v1 = v0 + g dt + R0 dv``,
    ``p1 = p0 + v0 dt + g dt^2 / 2 + R0 dp``."""
    dt = float(pim.deltaTij())
    R0 = T_w_b[:3, :3]
    p0 = T_w_b[:3, 3]
    dR = pim.deltaRij().matrix()
    dv = np.asarray(pim.deltaVij()).reshape(3)
    dp = np.asarray(pim.deltaPij()).reshape(3)
    T1 = np.eye(4)
    R1 = R0 @ dR
    u, _, vt = np.linalg.svd(R1)
    T1[:3, :3] = u @ vt
    T1[:3, 3] = p0 + v_w_b * dt + 0.5 * gravity_w * dt * dt + R0 @ dp
    v1 = v_w_b + gravity_w * dt + R0 @ dv
    return T1, v1


def make_imu_factor(
    keys_i: tuple[int, int, int],
    keys_j: tuple[int, int, int],
    pim: gtsam.PreintegratedCombinedMeasurements,
    gravity_key: int | None,
    gravity_magnitude: float,
) -> gtsam.NonlinearFactor:
    """A CombinedImuFactor between states i and j (keys (X, V, B) each); with ``gravity_key``
    (a Unit3 variable: the direction of the gravity vector in w) the gravity-direction variant."""
    xi, vi, bi = keys_i
    xj, vj, bj = keys_j
    if gravity_key is None:
        return gtsam.CombinedImuFactor(xi, vi, xj, vj, bi, bj, pim)
    return gtsam.CombinedImuFactorWithGravityDirection(
        xi, vi, xj, vj, bi, bj, gravity_key, pim, float(gravity_magnitude)
    )


def imu_missing(buffer: ImuBuffer, t_ns: int, max_gap_s: float) -> tuple[str, str] | None:
    """Why the IMU cannot reach the frame at ``t_ns``, as ``(count, reason)``, or None when it can.

    - No sample at or after the frame (``skipped_frames_imu_behind``): the frame is skipped rather
      than integrated up to by holding the last sample's value. A stream feeds the first sample
      after a frame before it (:func:`imu_through`), so this skips the frames after the IMU's end
      (one 12 ms after it, held, put T_b_c 0.6 mm / 0.005 deg off on an exact 3 s calibration).
    - The frame inside a hole of the IMU longer than ``max_gap_s`` (``skipped_frames_in_imu_gap``):
      nothing to integrate over; the first frame after the hole re-initializes the estimator.
    """
    last = buffer.t_last_ns
    if last is None or t_ns > last:
        older = "" if last is None else f" (newest sample {(t_ns - last) * 1e-6:.1f} ms older)"
        return "skipped_frames_imu_behind", f"no IMU data up to the frame{older}"
    before, after = buffer.around(t_ns)
    if before is not None and after is not None and (after - before) * 1e-9 > max_gap_s:
        return ("skipped_frames_in_imu_gap",
                f"the frame lies in an IMU gap of {(after - before) * 1e-9:.3f} s (limit max_imu_gap_s = "
                f"{max_gap_s} s)")
    return None


def imu_gap_reason(buffer: ImuBuffer, t0: int, t1: int, max_gap_s: float) -> str | None:
    """Why the IMU cannot bridge ``t0`` .. ``t1`` (no data, or a hole longer than ``max_gap_s``),
    None when it can."""
    iv = buffer.interval(t0, t1)
    if iv is None:
        return f"no IMU data between {t0} and {t1} ns"
    if iv.max_gap_s > max_gap_s:
        return f"IMU gap of {iv.max_gap_s:.3f} s before t = {t1} ns (limit max_imu_gap_s = {max_gap_s} s)"
    return None
