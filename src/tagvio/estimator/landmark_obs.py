"""The map point model's observations as arrays, their factors, and their reprojection errors
in one pass.

Every observation the model keeps (waiting for a second state, or in the problem as a projection
factor) is one row of an :class:`ObservationTable`: pose key, camera, pixel, camera centre at the
time (for the parallax test), and the factor once it has one. A landmark or a waiting point holds
a :class:`Track`: its rows and their pose keys, in observation order (one observation per camera
and state: a stereo rig gives a point two at one state).
The per-update work over all observations of the window (the chi-square gate's residuals) then
gathers arrays instead of walking Python objects: 1,600 observations in ~0.2 ms instead of ~2.4 ms.

Rows are appended; a row that leaves (gated, dropped, conditioned, its landmark gone) is simply no
longer referenced, and the table is compacted (rows renumbered, in order) when it fills.

Factors (:func:`projection_factor_maker`): gtsam's C++ projection factors on the camera's gtsam
calibration (``Cal3_S2``, ``Cal3DS2``, ``Cal3Fisheye``: the same model as
:class:`~tagvio.geometry.camera.PinholeCamera`, tested to agree). A radtan camera with ``k3 != 0``
has no gtsam calibration (``Cal3DS2`` has no k3): its observations are undistorted to normalized
coordinates ``x_n`` with the full model (:class:`UndistortedObservations`) and enter a projection
factor on the unit ``Cal3_S2`` with the noise carried through the distortion: with
``J = d uv / d x_n`` at the measurement, the information ``J^T J / sigma^2``, so the whitened
residual ``R (pi_n(p) - x_n)`` is the pixel residual over ``sigma`` to first order in the residual
(the neglected second-order term is ``|d2 uv / d x_n2| |e|^2``: below 1e-4 px for a pixel error of
1 px on EuRoC-like lenses) and the Huber weight acts on the same pixel error.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.estimator.intrinsics import make_map_point_factor
from tagvio.estimator.statics import StaticRegistry
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.distortion import distort_jacobian
from tagvio.geometry.gtsam_adapter import calibration_from_camera, has_calibration

__all__ = [
    "ObservationTable",
    "Track",
    "UndistortedObservations",
    "camera_factor_maker",
    "projection_factor_calibration",
    "projection_factor_maker",
    "reprojection_errors",
]

FloatArray = NDArray[np.float64]

_FIXED = {
    "Cal3DS2": "GenericProjectionFactorCal3DS2",
    "Cal3Fisheye": "GenericProjectionFactorCal3Fisheye",
    "Cal3_S2": "GenericProjectionFactorCal3_S2",
}
_ESTIMATED = {
    "Cal3DS2": "ProjectionFactorPPPCal3DS2",
    "Cal3Fisheye": "ProjectionFactorPPPCal3Fisheye",
    "Cal3_S2": "ProjectionFactorPPPCal3_S2",
}


def projection_factor_maker(
    K: Any, ext_key: int | None, T_b_c: FloatArray, noise: gtsam.noiseModel.Base,
    intrinsics: tuple[PinholeCamera, int] | None = None,
) -> Callable[[FloatArray, int, int], Any]:
    """``make(uv (2,), pose key, landmark key) -> factor``: gtsam's projection factor for the
    calibration ``K`` (Cal3DS2, Cal3Fisheye or Cal3_S2) with the extrinsics fixed at ``T_b_c``
    (``body_P_sensor``), or, with ``ext_key``, gtsam_unstable's factor on (pose, extrinsics,
    point). ``intrinsics`` (camera, key of its block): the camera's intrinsics are a variable,
    :func:`tagvio.estimator.intrinsics.make_map_point_factor` (``K`` unused)."""
    if intrinsics is not None:
        cam, intr_key = intrinsics
        T_bc = np.asarray(T_b_c, dtype=np.float64)
        return lambda uv, pk, lk: make_map_point_factor(cam, uv, noise, pk, lk, intr_key, ext_key,
                                                        None if ext_key is not None else T_bc)
    kind = type(K).__name__
    if ext_key is None:
        cls = getattr(gtsam, _FIXED[kind])
        body = gtsam.Pose3(T_b_c)
        return lambda uv, pk, lk: cls(uv, noise, pk, lk, K, False, False, body)
    import gtsam_unstable

    cls = getattr(gtsam_unstable, _ESTIMATED[kind])
    return lambda uv, pk, lk: cls(uv, noise, pk, ext_key, lk, K)


def camera_factor_maker(
    cal: Any, ext_key: int | None, T_b_c: FloatArray, noise: gtsam.noiseModel.Base, table: ObservationTable
) -> Callable[[FloatArray, int, int], Any]:
    """``make(uv (2,), pose key, landmark key) -> factor`` for ``cal``: a gtsam calibration
    (:func:`projection_factor_calibration`; then :func:`projection_factor_maker`) or the
    :class:`UndistortedObservations` of a camera gtsam has no calibration of (then each
    observation has its own noise, ``noise`` is unused, and the pixels are looked up in ``table``)."""
    if not isinstance(cal, UndistortedObservations):
        return projection_factor_maker(cal, ext_key, T_b_c, noise)
    K = cal.K

    def look(uv: FloatArray) -> tuple[FloatArray, Any]:
        return cal.lookup(uv, table)

    if ext_key is None:
        cls = getattr(gtsam, _FIXED["Cal3_S2"])
        body = gtsam.Pose3(T_b_c)
        return lambda uv, pk, lk: cls(*look(uv), pk, lk, K, False, False, body)
    import gtsam_unstable

    cls = getattr(gtsam_unstable, _ESTIMATED["Cal3_S2"])
    return lambda uv, pk, lk: cls(*look(uv), pk, ext_key, lk, K)


def projection_factor_calibration(camera: PinholeCamera, name: str, sigma_px: float, huber_k: float) -> Any:
    """What :func:`camera_factor_maker` takes for ``camera`` (observed as ``name``): its gtsam
    calibration, or, for a radtan camera with ``k3 != 0``, its :class:`UndistortedObservations`."""
    if has_calibration(camera):
        return calibration_from_camera(camera)
    return UndistortedObservations(camera, name, sigma_px, huber_k)


@dataclass
class Track:
    """Rows of one point's observations and their pose keys, oldest first."""

    rows: list[int] = field(default_factory=list)
    poses: list[int] = field(default_factory=list)

    def append(self, row: int, pose_key: int) -> None:
        self.rows.append(row)
        self.poses.append(pose_key)

    def pop_pose(self, pose_key: int) -> int | None:
        """Take one observation of state ``pose_key`` out of the track (the first; a stereo state
        has one per camera: call until None); returns its row (None when there is none left)."""
        if pose_key not in self.poses:
            return None
        k = self.poses.index(pose_key)
        del self.poses[k]
        return self.rows.pop(k)

    def keep(self, mask: Sequence[bool]) -> list[int]:
        """Keep the observations where ``mask`` is true; returns the rows of the others."""
        out = [r for r, m in zip(self.rows, mask) if not m]
        self.poses = [p for p, m in zip(self.poses, mask) if m]
        self.rows = [r for r, m in zip(self.rows, mask) if m]
        return out

    def __len__(self) -> int:
        return len(self.rows)


class ObservationTable:
    """Observation rows: ``pose`` (int64 key), ``cam`` (index into :attr:`cameras`), ``uv``
    (N, 2) px, ``c_w`` (N, 3) the camera centre in the world, ``factor`` (list)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.cameras: list[str] = []
        self._code: dict[str, int] = {}
        self.n = 0
        self.compactions = 0  # how often the rows were renumbered
        self._alloc(capacity)

    def _alloc(self, capacity: int) -> None:
        self.pose = np.zeros(capacity, dtype=np.int64)
        self.cam = np.zeros(capacity, dtype=np.int32)
        self.uv = np.zeros((capacity, 2))
        self.c_w = np.zeros((capacity, 3))
        self.factor: list[Any] = [None] * capacity

    @property
    def capacity(self) -> int:
        return int(self.pose.shape[0])

    def code(self, camera: str) -> int:
        c = self._code.get(camera)
        if c is None:
            c = self._code[camera] = len(self.cameras)
            self.cameras.append(camera)
        return c

    def room(self, k: int, tracks: Iterable[Track]) -> None:
        """Make room for ``k`` new rows: compact (rows renumbered in order, ``tracks`` updated: every
        track holding rows) and grow when the live rows fill half the table."""
        if self.n + k <= self.capacity:
            return
        tracks = list(tracks)
        live = np.zeros(self.n, dtype=bool)
        for t in tracks:
            live[t.rows] = True
        keep = np.flatnonzero(live)
        remap = np.full(self.n, -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        cap = self.capacity
        while 2 * (keep.size + k) > cap:
            cap *= 2
        old = (self.pose, self.cam, self.uv, self.c_w, self.factor)
        self._alloc(cap)
        m = keep.size
        self.pose[:m], self.cam[:m], self.uv[:m], self.c_w[:m] = (a[keep] for a in old[:4])
        self.factor[:m] = [old[4][i] for i in keep.tolist()]
        self.n = m
        self.compactions += 1
        for t in tracks:
            t.rows = remap[t.rows].tolist()

    def parallax_deg(self, first: list[int], last: list[int], p_w: FloatArray) -> FloatArray:
        """Angles (N,) between the rays from the camera centres of rows ``first`` and ``last`` to
        the points ``p_w`` (N, 3), degrees (NaN for a degenerate ray)."""
        r0, r1 = self.c_w[first] - p_w, self.c_w[last] - p_w
        with np.errstate(invalid="ignore", divide="ignore"):
            cosang = np.sum(r0 * r1, axis=1) / (np.linalg.norm(r0, axis=1) * np.linalg.norm(r1, axis=1))
        out: FloatArray = np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0)))
        return out

    def append(self, pose_key: int, camera: str, uv: FloatArray, c_w: FloatArray) -> int:
        """Rows for the observations ``uv`` (K, 2) of one camera at one state (call :meth:`room`
        first); returns the first row (the others follow)."""
        k = uv.shape[0]
        r0 = self.n
        self.pose[r0:r0 + k] = pose_key
        self.cam[r0:r0 + k] = self.code(camera)
        self.uv[r0:r0 + k] = uv
        self.c_w[r0:r0 + k] = c_w
        self.n += k
        return r0


class UndistortedObservations:
    """The observations of one camera that gtsam has no calibration of (radtan with ``k3 != 0``)
    as normalized coordinates with their own noise (module docstring): :meth:`lookup` gives
    ``(x_n (2,), noise)`` for a pixel of the camera's rows of a table. The rows appended since
    the last lookup are undistorted together (one vectorized call of the camera model: a single
    pixel costs about as much as a frame's), pixels not in the table one by one. A pixel without a
    preimage in the model's valid range (the frontend tracks none) gets a factor of no weight."""

    K = gtsam.Cal3_S2(1.0, 1.0, 0.0, 0.0, 0.0)  # the unit camera: pixels are normalized coordinates

    def __init__(self, camera: PinholeCamera, name: str, sigma_px: float, huber_k: float) -> None:
        self.camera = camera
        self.name = name
        self.inv_var = 1.0 / (sigma_px * sigma_px)
        self.huber = gtsam.noiseModel.mEstimator.Huber.Create(huber_k)
        self._void = gtsam.noiseModel.Isotropic.Sigma(2, 1e6)
        self._cache: dict[bytes, tuple[FloatArray, Any]] = {}
        self._table: ObservationTable | None = None  # the table scanned, its rows undistorted
        self._scanned = 0
        self._compactions = 0

    def lookup(self, uv: FloatArray, table: ObservationTable) -> tuple[FloatArray, Any]:
        """``(x_n (2,), noise)`` of the pixel ``uv`` (2,), a row of ``table`` or not."""
        uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(2)
        key = uv.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            self._scan(table)
            hit = self._cache.get(key)
            if hit is None:
                self._add(uv.reshape(1, 2))
                hit = self._cache[key]
        return hit

    def _scan(self, tab: ObservationTable) -> None:
        if tab is not self._table or tab.compactions != self._compactions:
            # another table (a reset) or rows renumbered: forget, undistort the live rows anew
            self._cache.clear()
            self._table, self._scanned, self._compactions = tab, 0, tab.compactions
        if tab.n <= self._scanned or self.name not in tab.cameras:
            return
        lo = self._scanned
        rows = lo + np.flatnonzero(tab.cam[lo:tab.n] == tab.code(self.name))
        self._scanned = tab.n
        if rows.size:
            self._add(tab.uv[rows])

    def _add(self, uv: FloatArray) -> None:
        cam = self.camera
        xn = cam.undistort(uv)
        ok = np.all(np.isfinite(xn), axis=1)
        xs = np.where(ok[:, None], xn, 0.0)
        j00, j01, j11 = distort_jacobian(cam.distortion, cam.dist_coeffs, xs[:, 0], xs[:, 1])
        # J = diag(fx, fy) [[j00, j01], [j01, j11]]; information J^T J / sigma^2
        a, b, c, d = cam.fx * j00, cam.fx * j01, cam.fy * j01, cam.fy * j11
        info = np.empty((uv.shape[0], 2, 2))
        info[:, 0, 0] = a * a + c * c
        info[:, 0, 1] = info[:, 1, 0] = a * b + c * d
        info[:, 1, 1] = b * b + d * d
        info *= self.inv_var
        for i in range(uv.shape[0]):
            key = np.ascontiguousarray(uv[i]).tobytes()
            if ok[i]:
                gauss = gtsam.noiseModel.Gaussian.Information(info[i])
                self._cache[key] = (xn[i].copy(), gtsam.noiseModel.Robust.Create(self.huber, gauss))
            else:
                self._cache[key] = (np.zeros(2), self._void)


def reprojection_errors(
    table: ObservationTable, rows: NDArray[np.intp], p_w: FloatArray, values: gtsam.Values,
    statics: StaticRegistry,
) -> FloatArray:
    """Pixel error norms (N,) of the observations ``rows`` of landmarks at ``p_w`` (N, 3), at the
    poses and extrinsics of ``values`` (inf where a point does not project); one gtsam lookup per
    pose, one camera model call per camera."""
    n = rows.shape[0]
    err = np.full(n, np.inf)
    if n == 0:
        return err
    keys, idx = np.unique(table.pose[rows], return_inverse=True)
    T_w_b = np.stack([values.atPose3(int(k)).matrix() for k in keys.tolist()])[idx.reshape(-1)]
    cams = table.cam[rows]
    uv = table.uv[rows]
    for code in sorted(set(np.unique(cams).tolist()), key=lambda c: table.cameras[c]):
        cam = table.cameras[code]
        m = cams == code
        cal = statics.camera(cam)
        assert cal is not None
        ext_key, T_b_c = statics.extrinsic(cam)
        if ext_key is not None and values.exists(ext_key):
            T_b_c = values.atPose3(ext_key).matrix()
        T = T_w_b[m] @ T_b_c  # T_w_c
        R, t = T[:, :3, :3], T[:, :3, 3]
        p_c = np.einsum("nji,nj->ni", R, p_w[m] - t)
        px, valid = cal.camera.project(p_c)
        e = np.linalg.norm(px - uv[m], axis=1)
        err[np.flatnonzero(m)] = np.where(valid, e, np.inf)
    return err


def shift_by_time_offset(prev: tuple[int, NDArray[np.int64], FloatArray] | None, t_ns: int,
                         ids: NDArray[np.int64], uv: FloatArray, t_d: float) -> FloatArray:
    """The pixels ``uv`` (N, 2) of tracks ``ids`` measured in an image taken at ``t_ns + t_d``
    (IMU clock; ``t_d`` the camera-IMU time offset beyond the calibrated one), moved to where
    they were at the state's time ``t_ns``: to first order ``uv - t_d * duv/dt``, each track's
    image velocity from ``prev`` (the same camera's previous frame: time, ids, pixels). Tracks
    not in ``prev`` (new ones) stay as they are. The map point factors are gtsam's C++
    projection factors (no time term): the offset enters their measurement instead, at its
    estimate when the observation arrives (as VINS-Fusion's feature velocity, with t_d fixed
    per observation)."""
    if prev is None or prev[0] >= t_ns or t_d == 0.0 or ids.size == 0:
        return uv
    t0, ids0, uv0 = prev
    _, i_now, i_prev = np.intersect1d(ids, ids0, assume_unique=True, return_indices=True)
    out = uv.copy()
    out[i_now] -= t_d * (uv[i_now] - uv0[i_prev]) / ((t_ns - t0) * 1e-9)
    return out
