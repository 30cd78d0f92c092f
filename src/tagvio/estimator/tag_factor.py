"""Tag corner reprojection: one vectorized gtsam CustomFactor per (frame, camera).

Residual of corner k (2 rows, whitened by the pixel sigma):
``r_k = (pi(T_b_c^-1 T_w_b^-1 T_w_t P_t,k) - u_k) / sigma``, with ``pi`` the camera model (with
distortion) and ``P_t,k`` the corner in its tag frame. Variables (gtsam keys, Pose3, local
coordinates ``xi = [omega, v]`` with the right perturbation ``T Exp(xi)``: gtsam 4.3's Pose3
retraction is the exponential map, verified in the tests): ``T_w_b`` always; ``T_b_c`` when the
camera's extrinsics are estimated; ``T_w_t`` for tags estimated online (map tags are constants);
the camera's intrinsics block ``theta`` (:mod:`tagvio.estimator.intrinsics`) when estimated
(``d r / d theta``: gtsam's calibration Jacobian, ``intrinsics.pixel_jacobian_intrinsics``).

Analytic Jacobians (``p_b = T_w_b^-1 p_w``, ``p_c = T_b_c^-1 p_b``, ``J = d pi / d p_c``):
- ``d r / d xi_wb = J R_b_c^T [ [p_b]x, -I ]``
- ``d r / d xi_bc = J [ [p_c]x, -I ]``
- ``d r / d xi_wt = J R_b_c^T R_w_b^T R_w_t [ -[P_t]x, I ]``

Camera-IMU time offset (optional, :class:`TimeOffsetTerm`). With ``t_imu = t_cam + t_d`` the
corners of the frame at ``t`` were seen at IMU time ``t + t_d``, at the body pose
``T_e = T_w_b Exp(t_d w)``, ``w = [omega_b, v_b]`` (first order in ``t_d``: constant body twist over
the offset), ``omega_b`` the bias-corrected gyroscope rate at ``t`` (a constant of the factor) and
``v_b = R_w_b^T v_w_b`` from the state's velocity variable. With ``H_e`` the Jacobian above at
``T_e``, ``xi = t_d w`` and ``J_r`` the right Jacobian of SE(3) (``Exp(xi + d) = Exp(xi) Exp(J_r d)``):
- ``d r / d xi_wb = H_e (Ad(Exp(-xi)) + t_d J_r [[0, 0], [[v_b]x, 0]])`` (``v_b`` turns with R_w_b)
- ``d r / d v_w = H_e J_r [0; t_d R_w_b^T]``
- ``d r / d t_d = H_e J_r w``
The extrinsic and tag Jacobians are those above at ``T_e``.

Robust loss, per corner. gtsam's ``noiseModel.Robust`` reweights a factor's whole residual
vector, which would let one bad corner down-weight all corners of an image. Instead each corner
is reweighted inside the factor, as iteratively reweighted least squares does: with
``e_k = |r_k|`` and the Huber weight ``w_k = min(1, k / e_k)``, the linearization (called with
Jacobians) returns ``sqrt(w_k) r_k`` and ``sqrt(w_k) J_k``, so the normal equations hold the exact
Huber gradient and Gauss-Newton Hessian; the error evaluation (called without Jacobians) returns
``r_k * sqrt(2 rho(e_k)) / e_k``, so that ``0.5 |r|^2`` equals the Huber cost ``rho`` that
Levenberg-Marquardt compares. Corners that do not project (behind the camera, outside the
distortion's valid range) contribute zero rows and are counted by :func:`reprojection_stats`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import gtsam
import numpy as np
from numpy.typing import NDArray

import tagvio.estimator.tag_kernel as tag_kernel
from tagvio.estimator.intrinsics import camera_at, pixel_jacobian_intrinsics
from tagvio.estimator.params import INTRINSICS
from tagvio.estimator.tag_fast import PixelErrors, cross_rows, fused_pair, fused_tags_pair
from tagvio.geometry.camera import PinholeCamera

__all__ = [
    "TagCornerFactorData",
    "TimeOffsetTerm",
    "camera_of",
    "corner_points_w",
    "exposure_pose",
    "huber_scale",
    "make_tag_corner_factor",
    "tag_corner_residuals",
]

FloatArray = NDArray[np.float64]
_FORWARD = np.array([0.0, 0.0, 1.0])
_NO_JACOBIAN = np.zeros((0, 6))  # the pose Jacobian of an evaluation without H (read-only use)


def huber_scale(e: FloatArray, k: float) -> tuple[FloatArray, FloatArray]:
    """Per-corner ``(sqrt(w), sqrt(2 rho(e)) / e)`` for whitened error norms ``e`` (N,)."""
    q = np.ones_like(e)  # k / e beyond the threshold, else 1 (both factors are then 1 exactly)
    np.divide(k, e, out=q, where=e > k)  # k may be infinite (plain least squares): q stays 1
    return np.sqrt(q), np.sqrt(np.maximum(2.0 * q - q * q, 0.0))


@dataclass(frozen=True)
class TimeOffsetTerm:
    """The camera-IMU time offset in a corner factor: ``key`` of the Vector1 ``t_d`` (s),
    ``velocity_key`` of the state's ``v_w_b``, ``omega_b`` (3,) the bias-corrected gyroscope rate
    at the frame (rad/s, body frame; a constant of the factor)."""

    key: int
    velocity_key: int
    omega_b: FloatArray


@dataclass(frozen=True)
class TagCornerFactorData:
    """The corners of one image of one camera, ready for a factor.

    ``uv`` (N, 2) measured raw pixels; ``P_t`` (N, 3) each corner in its tag's frame;
    ``tag_slot`` (N,) the index of the corner's tag in ``tag_T_w_t``/``tag_keys``;
    ``tag_T_w_t``: per tag its constant pose (None when a variable), ``tag_keys``: per tag its
    gtsam key (None when a constant); ``T_b_c`` the constant extrinsics (used when
    ``extrinsic_key`` is None); ``time_offset``: the camera-IMU time offset term, None when the
    offset is not estimated (the factor then has exactly the keys above); ``intrinsics_key``: the
    camera's intrinsics block (:mod:`tagvio.estimator.intrinsics`) when they are estimated
    (``camera`` is then the calibration it starts from, the factor projects at the variable).
    """

    camera: PinholeCamera
    uv: FloatArray
    P_t: FloatArray
    tag_slot: NDArray[np.int64]
    tag_T_w_t: tuple[FloatArray | None, ...]
    tag_keys: tuple[int | None, ...]
    T_b_c: FloatArray
    extrinsic_key: int | None
    pose_key: int
    time_offset: TimeOffsetTerm | None = None
    intrinsics_key: int | None = None

    @property
    def n_corners(self) -> int:
        return int(self.uv.shape[0])

    @cached_property
    def pixel_errors(self) -> PixelErrors | None:
        """The fused pixel errors of these corners where their world points and the extrinsics are
        constants and there is no time offset (the errors then depend on the pose alone), else
        None (made at first use, kept with the data)."""
        if self.time_offset is not None or self.extrinsic_key is not None or self.intrinsics_key is not None:
            return None
        tags = self.tag_T_w_t
        if any(T is None for T in tags):
            return None
        p_w = corner_points_w(self, [T for T in tags if T is not None])
        return PixelErrors.make(self.camera, self.uv, p_w, self.T_b_c)

    @cached_property
    def compiled_pixel_errors(self) -> Callable[[FloatArray, gtsam.Values], FloatArray | None] | None:
        """``(T, values) -> |uv_hat - uv|`` (N,) at the body pose ``T`` (the exposure pose where
        there is a time offset) and the extrinsics and estimated tags in ``values``, on the
        compiled loop (:mod:`tagvio.estimator.tag_kernel`); it returns None where a corner needs
        the general path. None where the loop does not run (numba absent, intrinsics estimated)."""
        if self.intrinsics_key is not None or tag_kernel.kernel() is None:
            return None
        lay = _Layout.of(self, [self.pose_key])
        fast, _ = _fast_pair(self, lay, 1.0, float("inf"))
        if fast is None:
            return None

        def at(T: FloatArray, values: gtsam.Values) -> FloatArray | None:
            got = _fused_at(fast, None, lay, values, T, None, 0)
            if got is None:
                return None
            r = got[0].reshape(-1, 2)
            return np.sqrt(np.sum(r * r, axis=1))

        return at


def camera_of(data: TagCornerFactorData, values: gtsam.Values) -> PinholeCamera:
    """The camera of ``data`` at ``values`` (at its intrinsics variable, when estimated)."""
    if data.intrinsics_key is None:
        return data.camera
    return camera_at(data.camera, INTRINSICS.read_array(values, data.intrinsics_key))


def corner_points_w(data: TagCornerFactorData, T_w_t: list[FloatArray]) -> FloatArray:
    """The corners (N, 3) in the world frame for tag poses ``T_w_t`` (one per slot)."""
    Rs = np.stack([T[:3, :3] for T in T_w_t])
    ts = np.stack([T[:3, 3] for T in T_w_t])
    return np.einsum("nij,nj->ni", Rs[data.tag_slot], data.P_t) + ts[data.tag_slot]


def tag_corner_residuals(
    data: TagCornerFactorData,
    T_w_b: FloatArray,
    T_b_c: FloatArray,
    p_w: FloatArray,
    sigma: float,
    jacobians: bool,
    tag_rotations: dict[int, FloatArray] | None = None,
    camera: PinholeCamera | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, dict[int, FloatArray], NDArray[np.bool_]]:
    """Whitened residuals ``r`` (N, 2) of the corners ``p_w`` (N, 3, world frame) and, when asked,
    Jacobians ``H_wb`` (N, 2, 6), ``H_bc`` (N, 2, 6) and ``H_wt[slot]`` (N, 2, 6, zero rows for other
    tags' corners) for the slots in ``tag_rotations`` (slot -> R_w_t), plus ``valid`` (N,).
    Invalid corners have zero residual and Jacobian rows. Uses ``a^T [p]x = (a x p)^T``.
    ``camera``: the model to project with (default ``data.camera``; estimated intrinsics)."""
    R_wb, t_wb = T_w_b[:3, :3], T_w_b[:3, 3]
    R_bc, t_bc = T_b_c[:3, :3], T_b_c[:3, 3]
    p_b = (p_w - t_wb) @ R_wb
    p_c = (p_b - t_bc) @ R_bc
    n = p_c.shape[0]
    ahead = p_c[:, 2] > 1e-6
    p_safe = np.where(ahead[:, None], p_c, _FORWARD) if not np.all(ahead) else p_c
    cam = data.camera if camera is None else camera
    if jacobians:
        uv, J, valid = cam.project_with_jacobian(p_safe)
    else:  # error evaluation only (most calls inside the optimizer): no Jacobian of the model
        uv, valid = cam.project(p_safe)
    valid = valid & ahead
    r = (uv - data.uv) * (1.0 / sigma)
    all_valid = bool(np.all(valid))
    if not all_valid:
        r[~valid] = 0.0
    empty = np.zeros((0, 2, 6))
    if not jacobians:
        return r, empty, empty, {}, valid
    Jc = J * (1.0 / sigma)  # (N, 2, 3)
    if not all_valid:
        Jc[~valid] = 0.0
    A = Jc @ R_bc.T  # d r / d p_b
    H_wb = np.empty((n, 2, 6))
    cross_rows(A, p_b, H_wb[:, :, :3])
    H_wb[:, :, 3:] = -A
    H_bc = np.empty((n, 2, 6))
    cross_rows(Jc, p_c, H_bc[:, :, :3])
    H_bc[:, :, 3:] = -Jc
    H_wt: dict[int, FloatArray] = {}
    if tag_rotations:
        B = A @ R_wb.T  # d r / d p_w
        for m, R_wt in tag_rotations.items():
            sel = data.tag_slot == m
            Hm = np.zeros((n, 2, 6))
            BR = B[sel] @ R_wt
            rot = np.empty((BR.shape[0], 2, 3))
            cross_rows(BR, data.P_t[sel], rot)
            Hm[sel, :, :3] = -rot
            Hm[sel, :, 3:] = BR
            H_wt[m] = Hm
    return r, H_wb, H_bc, H_wt, valid


def exposure_pose(data: TagCornerFactorData, values: gtsam.Values) -> FloatArray:
    """The body pose (4, 4) at which the factor's corners were seen: ``T_w_b`` of its state, moved
    by the time offset ``T_w_b Exp(t_d [omega_b, R_w_b^T v_w_b])`` when the factor has one."""
    T_w_b: FloatArray = values.atPose3(data.pose_key).matrix()
    to = data.time_offset
    if to is None:
        return T_w_b
    t_d = float(values.atVector(to.key)[0])
    v_b = T_w_b[:3, :3].T @ np.asarray(values.atVector(to.velocity_key)).reshape(3)
    xi = t_d * np.concatenate((np.asarray(to.omega_b, dtype=np.float64).reshape(3), v_b))
    return np.asarray(T_w_b @ gtsam.Pose3.Expmap(xi).matrix())


def _skew(a: FloatArray) -> FloatArray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _world_points(
    values: gtsam.Values,
    P_t: FloatArray,
    p_w_const: FloatArray,
    var_rows: list[tuple[int, int, NDArray[np.bool_]]],
) -> tuple[FloatArray, dict[int, FloatArray]]:
    """The corners in the world frame (constant tags precomputed in ``p_w_const``, the variable
    tags' rows at ``values``) and the variable tags' rotations by slot."""
    rots: dict[int, FloatArray] = {}
    if not var_rows:
        return p_w_const, rots
    p_w = p_w_const.copy()
    for m, k, sel in var_rows:
        Tt = values.atPose3(k).matrix()
        p_w[sel] = P_t[sel] @ Tt[:3, :3].T + Tt[:3, 3]
        rots[m] = Tt[:3, :3]
    return p_w, rots


@dataclass(frozen=True)
class _Layout:
    """What both corner factors derive from their data: keys, constant world points of the
    tags of known pose, and the rows of the tags estimated online."""

    keys: list[int]
    n: int
    T_b_c: FloatArray
    ext_key: int | None
    var_tags: list[tuple[int, int]]
    p_w_const: FloatArray
    var_rows: list[tuple[int, int, NDArray[np.bool_]]]
    intr_key: int | None = None

    @staticmethod
    def of(data: TagCornerFactorData, leading: list[int]) -> _Layout:
        """Keys ``leading`` (the pose, ...), then the extrinsics (when estimated), then the tags
        estimated online, then the intrinsics (when estimated)."""
        keys = list(leading)
        if data.extrinsic_key is not None:
            keys.append(data.extrinsic_key)
        var_tags = [(m, k) for m, k in enumerate(data.tag_keys) if k is not None]
        keys.extend(k for _, k in var_tags)
        if data.intrinsics_key is not None:
            keys.append(data.intrinsics_key)
        const_tags = list(data.tag_T_w_t)
        if sum(T is not None for T in const_tags) + len(var_tags) != len(const_tags):
            raise ValueError("tag corner factor: every tag needs a constant pose or a key")
        # world points of the constant tags, computed once; rows of variable tags are overwritten
        p_w_const = corner_points_w(data, [T if T is not None else np.eye(4) for T in const_tags])
        return _Layout(
            keys, data.n_corners, np.asarray(data.T_b_c, dtype=np.float64), data.extrinsic_key, var_tags,
            p_w_const, [(m, k, data.tag_slot == m) for m, k in var_tags], data.intrinsics_key,
        )

    def T_b_c_at(self, values: gtsam.Values) -> FloatArray:
        return values.atPose3(self.ext_key).matrix() if self.ext_key is not None else self.T_b_c

    def intrinsics_jacobian(self, cam: PinholeCamera, T_w_b: FloatArray, T_b_c: FloatArray, p_w: FloatArray,
                            valid: NDArray[np.bool_], sigma: float, sw3: FloatArray) -> FloatArray:
        """The IRLS-weighted ``d r / d theta`` (2N, len(theta)) of the corners ``p_w``."""
        p_c = ((p_w - T_w_b[:3, 3]) @ T_w_b[:3, :3] - T_b_c[:3, 3]) @ T_b_c[:3, :3]
        z = np.where(valid, p_c[:, 2], 1.0)
        Hk = pixel_jacobian_intrinsics(cam, p_c[:, :2] / z[:, None]) * (1.0 / sigma)
        Hk[~valid] = 0.0
        return (Hk * sw3).reshape(2 * self.n, -1)

    def static_jacobians(
        self, H: list[FloatArray], first: int, H_bc: FloatArray, H_wt: dict[int, FloatArray], sw3: FloatArray
    ) -> None:
        """The IRLS-weighted Jacobians of the extrinsics and the online tags, from ``H[first]`` on."""
        i = first
        if self.ext_key is not None:
            H[i] = (H_bc * sw3).reshape(2 * self.n, 6)
            i += 1
        for m, _k in self.var_tags:
            H[i] = (H_wt[m] * sw3).reshape(2 * self.n, 6)
            i += 1


def _general_path(
    data: TagCornerFactorData, lay: _Layout, values: gtsam.Values, T_pose: FloatArray,
    H: list[FloatArray] | None, sigma_px: float, huber_k: float, first_static: int,
) -> tuple[FloatArray, FloatArray]:
    """The general path of a corner factor projected from the body pose ``T_pose`` (the state's,
    or the exposure pose): the Huber-scaled residual (without ``H``) or the IRLS-weighted residual
    and pose Jacobian (2N, 6), filling the static parameters' Jacobians into ``H`` from
    ``first_static`` on and the intrinsics' last."""
    n = lay.n
    p_w, rots = _world_points(values, data.P_t, lay.p_w_const, lay.var_rows)
    cam = camera_of(data, values)
    T_b_c = lay.T_b_c_at(values)
    r, H_p, H_bc, H_wt, valid = tag_corner_residuals(
        data, T_pose, T_b_c, p_w, sigma_px, H is not None, rots, cam
    )
    e = np.sqrt(np.einsum("ni,ni->n", r, r))
    sw, se = huber_scale(e, huber_k)
    if H is None:
        return (r * se[:, None]).reshape(2 * n), _NO_JACOBIAN
    sw3 = sw[:, None, None]
    lay.static_jacobians(H, first_static, H_bc, H_wt, sw3)
    if lay.intr_key is not None:
        H[-1] = lay.intrinsics_jacobian(cam, T_pose, T_b_c, p_w, valid, sigma_px, sw3)
    return (r * sw[:, None]).reshape(2 * n), (H_p * sw3).reshape(2 * n, 6)


def _fast_pair(data: TagCornerFactorData, lay: _Layout, sigma_px: float, huber_k: float) -> tuple[Any, Any]:
    """The fused ``(error, lin)`` (:func:`~tagvio.estimator.tag_fast.fused_pair`) where the
    factor's intrinsics are fixed (the extrinsics may be a variable); with tags estimated online
    the compiled one (:func:`~tagvio.estimator.tag_fast.fused_tags_pair`); else ``(None, None)``:
    the general path."""
    if lay.intr_key is not None:
        return None, None
    if lay.var_rows:
        pair = fused_tags_pair(data.camera, data.uv, data.P_t, data.tag_slot, lay.p_w_const,
                               [m for m, _ in lay.var_tags], lay.T_b_c, sigma_px, huber_k)
        return (None, None) if pair is None else pair
    return fused_pair(data.camera, data.uv, lay.p_w_const, lay.T_b_c, sigma_px, huber_k)


def _fused_at(
    fast: Any, fast_lin: Any, lay: _Layout, values: gtsam.Values, T_pose: FloatArray,
    H: list[FloatArray] | None, ext_slot: int,
) -> tuple[FloatArray, FloatArray] | None:
    """The fused ``(residual, pose Jacobian)`` at the body pose ``T_pose`` (the Jacobian only with
    ``H``; the extrinsic one written into ``H[ext_slot]``, the estimated tags' after it), or None:
    the general path."""
    T_b_c_var = values.atPose3(lay.ext_key).matrix() if lay.ext_key is not None else None
    tags = None
    if lay.var_tags:
        tags = np.empty((len(lay.var_tags), 4, 4))
        for m, (_, k) in enumerate(lay.var_tags):
            tags[m] = values.atPose3(k).matrix()
    if H is None:
        out = fast(T_pose, T_b_c_var) if tags is None else fast(T_pose, T_b_c_var, tags)
        return None if out is None else (out, _NO_JACOBIAN)
    res = fast_lin(T_pose, T_b_c_var) if tags is None else fast_lin(T_pose, T_b_c_var, tags)
    if res is None:
        return None
    if res[2] is not None:
        H[ext_slot] = res[2]
    if tags is not None:
        first = ext_slot + (lay.ext_key is not None)
        for m in range(tags.shape[0]):
            H[first + m] = res[3][m]
    return res[0], res[1]


def make_tag_corner_factor(data: TagCornerFactorData, sigma_px: float, huber_k: float) -> gtsam.CustomFactor:
    """The CustomFactor for ``data`` (unit noise model: whitening and robust weights inside).

    Keys: the pose, then (with a time offset) the velocity and ``t_d``, then the extrinsics (when
    estimated) and the tags estimated online."""
    if data.time_offset is not None:
        return _make_time_offset_factor(data, data.time_offset, sigma_px, huber_k)
    lay = _Layout.of(data, [data.pose_key])
    n = lay.n
    fast, fast_lin = _fast_pair(data, lay, sigma_px, huber_k)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
        T_w_b = values.atPose3(data.pose_key).matrix()
        got = _fused_at(fast, fast_lin, lay, values, T_w_b, H, 1) if fast is not None else None
        if got is not None:
            if H is not None:
                H[0] = got[1]
            return got[0]
        r_w, H_wb = _general_path(data, lay, values, T_w_b, H, sigma_px, huber_k, 1)
        if H is not None:
            H[0] = H_wb
        return r_w

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * n), lay.keys, error)


def _make_time_offset_factor(
    data: TagCornerFactorData, to: TimeOffsetTerm, sigma_px: float, huber_k: float
) -> gtsam.CustomFactor:
    """The corner factor with the camera-IMU time offset (module docstring): keys pose, velocity,
    ``t_d``, then the extrinsics and variable tags as in :func:`make_tag_corner_factor`."""
    pose_key, vel_key, td_key = data.pose_key, to.velocity_key, to.key
    lay = _Layout.of(data, [pose_key, vel_key, td_key])
    n = lay.n
    omega_b = np.asarray(to.omega_b, dtype=np.float64).reshape(3)
    fast, fast_lin = _fast_pair(data, lay, sigma_px, huber_k)
    expo = tag_kernel.exposure()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
        T_w_b = values.atPose3(pose_key).matrix()
        R_wb = T_w_b[:3, :3]
        t_d = float(values.atVector(td_key)[0])
        if H is None and expo is not None:  # the error alone: the exposure pose compiled
            T_e = np.empty((4, 4))
            expo(T_w_b, values.atVector(vel_key), omega_b, t_d, T_e)
        else:
            v_b = R_wb.T @ np.asarray(values.atVector(vel_key)).reshape(3)
            w = np.concatenate((omega_b, v_b))
            xi = t_d * w
            E = gtsam.Pose3.Expmap(xi)
            T_e = T_w_b @ E.matrix()
        # the fused projection at the exposure pose, else the general path
        got = _fused_at(fast, fast_lin, lay, values, T_e, H, 3) if fast is not None else None
        r_w, He = got if got is not None else _general_path(data, lay, values, T_e, H, sigma_px, huber_k, 3)
        if H is None:
            return r_w
        Jr = np.asarray(gtsam.Pose3.ExpmapDerivative(xi))
        A = np.array(E.inverse().AdjointMap())
        A[:, :3] += t_d * (Jr[:, 3:] @ _skew(v_b))
        H[0] = He @ A
        H[1] = He @ (t_d * (Jr[:, 3:] @ R_wb.T))
        H[2] = (He @ (Jr @ w)).reshape(2 * n, 1)
        return r_w

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * n), lay.keys, error)
