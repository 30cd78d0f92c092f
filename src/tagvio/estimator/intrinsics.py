"""Camera intrinsics as a parameter block (``K(k)``, kind ``intrinsics`` of the registry).

The block of camera k is a gtsam Vector ``theta`` of the camera's own parameters, in Kalibr's
order, without gtsam's skew (tagvio's cameras have none):

- ``radtan``: ``(fx, fy, cx, cy, k1, k2, p1, p2)``, or ``(..., k3)`` for a camera calibrated with k3;
- ``equidistant``: ``(fx, fy, cx, cy, k1, k2, k3, k4)``;
- ``none``: ``(fx, fy, cx, cy)``.

The pixel Jacobian with respect to ``theta`` (:func:`pixel_jacobian_intrinsics`) is gtsam's own:
``Cal3DS2.uncalibrate`` (radtan with four coefficients) and ``Cal3Fisheye.uncalibrate``
(equidistant), with the skew column dropped; gtsam has no calibration with k3, so radtan with k3
and ``none`` use the closed form of the same model. The Jacobians with respect to the point come
from :class:`~tagvio.geometry.camera.PinholeCamera` at ``theta`` (:func:`camera_at`), which models
the same projection; the tests check both against numeric derivatives of the pixels.

Prior (:func:`intrinsics_prior`): ``theta`` around the calibration, ``intrinsics_prior_sigma_px``
on fx, fy, cx, cy and ``intrinsics_prior_sigma_dist`` on the distortion coefficients.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EstimatorError
from tagvio.estimator.params import INTRINSICS
from tagvio.geometry.camera import PinholeCamera

__all__ = [
    "camera_at",
    "intrinsics_names",
    "intrinsics_prior",
    "intrinsics_vector",
    "make_map_point_factor",
    "pixel_jacobian_intrinsics",
]

FloatArray = NDArray[np.float64]

_DIST_NAMES = {
    "radtan": ("k1", "k2", "p1", "p2", "k3"),
    "equidistant": ("k1", "k2", "k3", "k4"),
    "none": (),
}


def intrinsics_names(cam: PinholeCamera) -> tuple[str, ...]:
    """The names of the block's entries for camera ``cam`` (its model and number of coefficients)."""
    n = len(cam.dist_coeffs)
    return ("fx", "fy", "cx", "cy", *_DIST_NAMES[cam.distortion][:n])


def intrinsics_vector(cam: PinholeCamera) -> FloatArray:
    """``theta`` of camera ``cam`` (module docstring)."""
    return np.array([cam.fx, cam.fy, cam.cx, cam.cy, *cam.dist_coeffs], dtype=np.float64)


def camera_at(cam: PinholeCamera, theta: FloatArray) -> PinholeCamera:
    """Camera ``cam`` (size, model) with the intrinsics ``theta``."""
    t = np.asarray(theta, dtype=np.float64).reshape(-1)
    if t.shape[0] != 4 + len(cam.dist_coeffs):
        raise EstimatorError(f"intrinsics block of {t.shape[0]} values for a {cam.distortion} camera "
                             f"with {len(cam.dist_coeffs)} distortion coefficients")
    return cam.with_params(t)


def intrinsics_prior(key: int, cam: PinholeCamera, sigma_px: float, sigma_dist: float,
                     theta: FloatArray | None = None) -> gtsam.NonlinearFactor:
    """The prior on camera ``cam``'s block ``key`` around ``theta`` (default: its calibration)."""
    t0 = intrinsics_vector(cam) if theta is None else np.asarray(theta, dtype=np.float64)
    sig = np.r_[[sigma_px] * 4, [sigma_dist] * len(cam.dist_coeffs)]
    return INTRINSICS.prior(key, t0, gtsam.noiseModel.Diagonal.Sigmas(sig))


def _gtsam_jacobian(cal: gtsam.Cal3DS2 | gtsam.Cal3Fisheye, xn: FloatArray) -> FloatArray:
    """gtsam's d uv / d calibration (N, 2, 9) at the normalized points ``xn``."""
    out = np.empty((xn.shape[0], 2, 9))
    D = np.zeros((2, 9), order="F")
    for i, p in enumerate(xn):
        cal.uncalibrate(p, D, None)
        out[i] = D
    return out


_NO_SKEW = [0, 1, 3, 4, 5, 6, 7, 8]  # gtsam's (fx, fy, s, u0, v0, d1..d4) without s


def pixel_jacobian_intrinsics(cam: PinholeCamera, xn: FloatArray) -> FloatArray:
    """``d uv / d theta`` (N, 2, len(theta)) of camera ``cam`` at the normalized (undistorted)
    points ``xn`` (N, 2)."""
    xn = np.asarray(xn, dtype=np.float64).reshape(-1, 2)
    c = cam.dist_coeffs
    if cam.distortion == "radtan" and len(c) == 4:
        cal = gtsam.Cal3DS2(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, *c)
        return _gtsam_jacobian(cal, xn)[:, :, _NO_SKEW]
    if cam.distortion == "equidistant":
        fish = gtsam.Cal3Fisheye(cam.fx, cam.fy, 0.0, cam.cx, cam.cy, *c)
        return _gtsam_jacobian(fish, xn)[:, :, _NO_SKEW]
    x, y = xn[:, 0], xn[:, 1]
    n = xn.shape[0]
    J = np.zeros((n, 2, 4 + len(c)))
    if cam.distortion == "none":
        xd, yd = x, y
    else:  # radtan with k3: u = fx xd + cx, xd = x radial + 2 p1 x y + p2 (r2 + 2 x^2), ...
        k1, k2, p1, p2, k3 = c
        r2 = x * x + y * y
        r4 = r2 * r2
        r6 = r4 * r2
        radial = 1.0 + k1 * r2 + k2 * r4 + k3 * r6
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        for col, r in ((4, r2), (5, r4), (8, r6)):
            J[:, 0, col] = cam.fx * x * r
            J[:, 1, col] = cam.fy * y * r
        J[:, 0, 6] = cam.fx * 2 * x * y
        J[:, 1, 6] = cam.fy * (r2 + 2 * y * y)
        J[:, 0, 7] = cam.fx * (r2 + 2 * x * x)
        J[:, 1, 7] = cam.fy * 2 * x * y
    J[:, 0, 0] = xd
    J[:, 1, 1] = yd
    J[:, 0, 2] = 1.0
    J[:, 1, 3] = 1.0
    return J


def _cross(a: FloatArray) -> FloatArray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def make_map_point_factor(cam: PinholeCamera, uv: FloatArray, noise: gtsam.noiseModel.Base, pose_key: int,
                          point_key: int, intrinsics_key: int, ext_key: int | None = None,
                          T_b_c: FloatArray | None = None) -> gtsam.CustomFactor:
    """The projection of map point ``point_key`` (Point3 ``p_w``) into camera ``cam`` at the body
    pose ``pose_key`` with the camera's intrinsics a variable: residual ``pi_theta(p_c) - uv``
    (2,), ``p_c = T_b_c^-1 T_w_b^-1 p_w``, keys ``pose, [extrinsics,] point, intrinsics``; the
    extrinsics are the variable ``ext_key`` or the constant ``T_b_c``. gtsam has no factor on a body
    pose with constant extrinsics and variable intrinsics (``GeneralSFMFactor2`` takes the camera
    pose, ``ProjectionFactorPPPC`` variable extrinsics and a Cal3 with skew): this fused one uses
    the same Jacobians as the tag corner factor. A point behind the camera (or outside the
    model's valid range) gives a zero residual and Jacobians."""
    if ext_key is None and T_b_c is None:
        raise ValueError("map point factor: give the extrinsics' key or their constant T_b_c")
    meas = np.asarray(uv, dtype=np.float64).reshape(2)
    T_bc_const = None if T_b_c is None else np.asarray(T_b_c, dtype=np.float64)
    keys = [pose_key] + ([ext_key] if ext_key is not None else []) + [point_key, intrinsics_key]
    m = 4 + len(cam.dist_coeffs)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[FloatArray] | None) -> FloatArray:
        T_w_b = values.atPose3(pose_key).matrix()
        T_bc = values.atPose3(ext_key).matrix() if ext_key is not None else T_bc_const
        assert T_bc is not None
        theta = INTRINSICS.read_array(values, intrinsics_key)
        c = camera_at(cam, theta)
        p_w = np.asarray(values.atPoint3(point_key), dtype=np.float64).reshape(3)
        R_wb, R_bc = T_w_b[:3, :3], T_bc[:3, :3]
        p_b = R_wb.T @ (p_w - T_w_b[:3, 3])
        p_c = R_bc.T @ (p_b - T_bc[:3, 3])
        ok = p_c[2] > 1e-6
        if ok:
            uv_hat, J, valid = c.project_with_jacobian(p_c[None])
            ok = bool(valid[0])
        if not ok:
            if H is not None:
                for i, k in enumerate(keys):
                    H[i] = np.zeros((2, m if k == intrinsics_key else 3 if k == point_key else 6))
            return np.zeros(2)
        if H is not None:
            Jp = J[0]
            A = Jp @ R_bc.T  # d uv / d p_b
            H[0] = np.hstack((A @ _cross(p_b), -A))
            i = 1
            if ext_key is not None:
                H[1] = np.hstack((Jp @ _cross(p_c), -Jp))
                i = 2
            H[i] = A @ R_wb.T
            H[i + 1] = pixel_jacobian_intrinsics(c, (p_c[:2] / p_c[2])[None])[0]
        return np.asarray(uv_hat[0] - meas)

    return gtsam.CustomFactor(noise, keys, error)
