"""Camera models: pinhole with radial-tangential (radtan) or equidistant (equi) distortion.

Frames and units:
- ``p_c`` (N, 3): points in the camera's OpenCV optical frame (x right, y down, z forward), metres.
- ``xn`` (N, 2): normalized, undistorted image coordinates ``(x/z, y/z)`` (dimensionless).
- ``uv`` (N, 2): raw (distorted) pixel coordinates in the OpenCV convention: the centre of the
  top-left pixel is ``(0, 0)``, so the image spans ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``.

Models (identical to OpenCV, tested against it):
- ``none``: ``uv = K xn``.
- ``radtan`` (EuRoC ``radial-tangential``, Kalibr ``radtan``, OpenCV's default model):
  ``(k1, k2, p1, p2[, k3])``.
- ``equidistant`` (Kalibr ``equi``, OpenCV ``fisheye``): ``(k1, k2, k3, k4)`` acting on the angle
  ``theta = atan(r)`` of the ray.

A projection is ``valid`` when the point is in front of the camera (``z > 1e-6``) and inside the
range where the model's radial distortion is monotonic (so the projection is invertible). Points
with ``z <= 1e-6`` get NaN pixels (and NaN Jacobians); points beyond the monotonic range get
finite values but ``valid == False``. Non-finite input raises :class:`GeometryError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import GeometryError
from tagvio.geometry.distortion import coeff_jacobian, distort, distort_jac, smallest_positive_root

__all__ = ["MIN_DEPTH", "Distortion", "PinholeCamera", "distortion_from_name"]

Distortion = Literal["none", "radtan", "equidistant"]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

MIN_DEPTH = 1e-6  # metres: points closer to the image plane (or behind it) do not project

_N_COEFFS: dict[str, tuple[int, ...]] = {"none": (0,), "radtan": (4, 5), "equidistant": (4,)}
_ALIASES: dict[str, Distortion] = {
    "none": "none",
    "": "none",
    "pinhole": "none",
    "radtan": "radtan",
    "radial-tangential": "radtan",
    "radial_tangential": "radtan",
    "plumb_bob": "radtan",
    "equidistant": "equidistant",
    "equi": "equidistant",
    "fisheye": "equidistant",
}
_COEFF_NAMES: dict[str, tuple[str, ...]] = {
    "none": (),
    "radtan": ("k1", "k2", "p1", "p2", "k3"),
    "equidistant": ("k1", "k2", "k3", "k4"),
}
_UNDISTORT_MAX_ITER = 50
_UNDISTORT_TOL = 1e-15  # normalized units: iterate until the residual norm is below this
_UNDISTORT_FAIL = 1e-10  # normalized units (~5e-8 px): a larger final residual gives NaN


def distortion_from_name(name: str) -> Distortion:
    """Map a distortion model name of EuRoC, Kalibr, ROS or OpenCV to tagvio's name.

    ``radial-tangential``/``radtan``/``plumb_bob`` -> ``radtan``; ``equidistant``/``equi``/``fisheye``
    -> ``equidistant``; ``none``/``pinhole``/empty -> ``none``.
    """
    key = str(name).strip().lower()
    if key not in _ALIASES:
        raise GeometryError(
            f"unknown distortion model {name!r}; use one of radtan (radial-tangential, plumb_bob), "
            "equidistant (equi, fisheye) or none"
        )
    return _ALIASES[key]


def _check_points(a: ArrayLike, cols: int, what: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise GeometryError(f"{what}: expected an array of shape (N, {cols}), got {arr.shape}; reshape it")
    if not np.all(np.isfinite(arr)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(arr), axis=1))[0])
        raise GeometryError(f"{what}: row {bad} has NaN or infinite values ({arr[bad].tolist()})")
    return arr


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics with optional distortion.

    ``dist_coeffs``: radtan ``(k1, k2, p1, p2)`` or ``(k1, k2, p1, p2, k3)`` (OpenCV order);
    equidistant ``(k1, k2, k3, k4)`` (Kalibr ``equi`` / OpenCV fisheye); none ``()``.
    ``width``/``height`` in pixels, ``fx, fy, cx, cy`` in pixels (OpenCV convention).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: Distortion = "none"
    dist_coeffs: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in ("width", "height"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise GeometryError(f"PinholeCamera: {name} must be a positive integer of pixels, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("fx", "fy", "cx", "cy"):
            v = getattr(self, name)
            try:
                f = float(v)
            except (TypeError, ValueError):
                raise GeometryError(f"PinholeCamera: {name} must be a number, got {v!r}") from None
            if not math.isfinite(f):
                raise GeometryError(f"PinholeCamera: {name} must be finite, got {v!r}")
            object.__setattr__(self, name, f)
        if self.fx <= 0.0 or self.fy <= 0.0:
            raise GeometryError(
                f"PinholeCamera: focal lengths must be positive, got fx={self.fx}, fy={self.fy}"
            )
        if self.distortion not in _N_COEFFS:
            raise GeometryError(
                f"PinholeCamera: unknown distortion model {self.distortion!r}; use 'none', 'radtan' or "
                "'equidistant' (distortion_from_name() maps EuRoC/Kalibr/ROS names)"
            )
        try:
            coeffs = tuple(float(c) for c in np.asarray(self.dist_coeffs, dtype=np.float64).ravel())
        except (TypeError, ValueError):
            raise GeometryError(
                f"PinholeCamera: dist_coeffs must be numbers, got {self.dist_coeffs!r}"
            ) from None
        allowed = _N_COEFFS[self.distortion]
        if len(coeffs) not in allowed:
            want = " or ".join(str(n) for n in allowed)
            raise GeometryError(
                f"PinholeCamera: distortion {self.distortion!r} takes {want} coefficients, got {len(coeffs)} "
                f"({list(coeffs)})"
            )
        if not all(math.isfinite(c) for c in coeffs):
            raise GeometryError(f"PinholeCamera: dist_coeffs must be finite, got {list(coeffs)}")
        object.__setattr__(self, "dist_coeffs", coeffs)

    # ------------------------------------------------------------------------------ construction

    @classmethod
    def from_opencv(
        cls,
        K: ArrayLike,
        dist: ArrayLike,
        width: int,
        height: int,
        *,
        fisheye: bool = False,
    ) -> PinholeCamera:
        """Build from an OpenCV camera matrix and distortion vector.

        ``fisheye=False``: ``dist`` of 0, 4 or 5 entries (radtan; all-zero gives ``none``);
        ``fisheye=True``: 4 entries (``cv2.fisheye``, equidistant).
        """
        Km = np.asarray(K, dtype=np.float64)
        if Km.shape != (3, 3):
            raise GeometryError(f"PinholeCamera.from_opencv: K must be 3x3, got shape {Km.shape}")
        if abs(Km[0, 1]) > 1e-12 or np.any(np.abs(Km[2] - [0.0, 0.0, 1.0]) > 1e-12) or abs(Km[1, 0]) > 1e-12:
            raise GeometryError(
                f"PinholeCamera.from_opencv: K must be [[fx,0,cx],[0,fy,cy],[0,0,1]], got {Km}"
            )
        d = tuple(float(c) for c in np.asarray(dist, dtype=np.float64).ravel())
        model: Distortion
        if fisheye:
            model = "equidistant"
        elif len(d) == 0 or not any(d):
            model, d = "none", ()
        else:
            model = "radtan"
        return cls(int(width), int(height), Km[0, 0], Km[1, 1], Km[0, 2], Km[1, 2], model, d)

    @property
    def K(self) -> FloatArray:
        """The 3x3 camera matrix ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` (pixels)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_opencv(self) -> tuple[FloatArray, FloatArray]:
        """``(K (3, 3), dist (k,))`` for OpenCV: radtan -> ``cv2.projectPoints`` order (4 or 5);
        equidistant -> the 4 coefficients of ``cv2.fisheye``; none -> 4 zeros."""
        if self.distortion == "none":
            return self.K, np.zeros(4)
        return self.K, np.array(self.dist_coeffs, dtype=np.float64)

    as_opencv = to_opencv

    @property
    def param_names(self) -> tuple[str, ...]:
        """Names of :meth:`as_params`: ``fx, fy, cx, cy`` then the distortion coefficients
        (radtan ``k1, k2, p1, p2[, k3]``, equidistant ``k1, k2, k3, k4``)."""
        return ("fx", "fy", "cx", "cy", *_COEFF_NAMES[self.distortion][: len(self.dist_coeffs)])

    def as_params(self) -> FloatArray:
        """The intrinsics as one vector ``[fx, fy, cx, cy, *dist_coeffs]`` (:attr:`param_names`):
        the columns of :meth:`project_with_jacobians`' intrinsics Jacobian."""
        return np.array((self.fx, self.fy, self.cx, self.cy, *self.dist_coeffs), dtype=np.float64)

    @classmethod
    def from_params(
        cls, params: ArrayLike, width: int, height: int, distortion: Distortion = "none"
    ) -> PinholeCamera:
        """The camera of an intrinsics vector ``[fx, fy, cx, cy, *dist_coeffs]`` (:meth:`as_params`)."""
        v = np.asarray(params, dtype=np.float64).ravel()
        if v.size < 4:
            raise GeometryError(
                f"PinholeCamera.from_params: expected fx, fy, cx, cy and coefficients, got {v}"
            )
        return cls(width, height, v[0], v[1], v[2], v[3], distortion, tuple(v[4:].tolist()))

    def with_params(self, params: ArrayLike) -> PinholeCamera:
        """This camera (size, model) with other intrinsics ``[fx, fy, cx, cy, *dist_coeffs]``."""
        return PinholeCamera.from_params(params, self.width, self.height, self.distortion)

    # ------------------------------------------------------------------------ monotonic range

    @cached_property
    def max_radius2(self) -> float:
        """Squared normalized radius ``r^2 = x^2 + y^2`` up to which the projection is valid.

        radtan: first zero of ``d/dr [r (1 + k1 r^2 + k2 r^4 + k3 r^6)]``; equidistant: ``tan^2`` of
        the angle where ``d theta_d / d theta`` first vanishes, capped at 90 degrees; none: inf.
        """
        c = self.dist_coeffs
        if self.distortion == "radtan":
            k3 = c[4] if len(c) == 5 else 0.0
            return smallest_positive_root([1.0, 3.0 * c[0], 5.0 * c[1], 7.0 * k3])
        if self.distortion == "equidistant":
            th_max = self.max_theta
            return math.inf if th_max >= math.pi / 2 else math.tan(th_max) ** 2
        return math.inf

    @cached_property
    def max_theta(self) -> float:
        """Largest ray angle from the optical axis (rad) that projects validly (equidistant)."""
        if self.distortion != "equidistant":
            return math.atan(math.sqrt(self.max_radius2)) if math.isfinite(self.max_radius2) else math.pi / 2
        k1, k2, k3, k4 = self.dist_coeffs
        s = smallest_positive_root([1.0, 3.0 * k1, 5.0 * k2, 7.0 * k3, 9.0 * k4])
        return min(math.sqrt(s), math.pi / 2) if math.isfinite(s) else math.pi / 2

    # ------------------------------------------------------------------ distortion (normalized)

    def _distort_n(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Undistorted normalized ``(x, y)`` -> distorted normalized ``(xd, yd)`` and d(xd,yd)/d(x,y)."""
        return self._distort(x, y, True)  # type: ignore[return-value]

    def _distort_only(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """:meth:`_distort_n` without the Jacobian (the optimizer's error evaluations)."""
        xd, yd, _ = self._distort(x, y, False)
        return xd, yd

    def _distort(
        self, x: FloatArray, y: FloatArray, jac: bool
    ) -> tuple[FloatArray, FloatArray, FloatArray | None]:
        if not jac:
            xd, yd = distort(self.distortion, self.dist_coeffs, x, y)
            return xd, yd, None
        xd, yd, j00, j01, j11 = distort_jac(self.distortion, self.dist_coeffs, x, y)
        J = np.empty((x.shape[0], 2, 2))
        J[:, 0, 0] = j00
        J[:, 0, 1] = j01
        J[:, 1, 0] = j01
        J[:, 1, 1] = j11
        return xd, yd, J

    def _in_range(self, x: FloatArray, y: FloatArray) -> BoolArray:
        r2max = self.max_radius2
        if not math.isfinite(r2max):
            return np.ones(x.shape[0], dtype=bool)
        return np.asarray((x * x + y * y) < r2max, dtype=bool)

    def distort(self, xn: ArrayLike) -> FloatArray:
        """Normalized undistorted coordinates (N, 2) -> raw pixel coordinates (N, 2)."""
        a = _check_points(xn, 2, "PinholeCamera.distort")
        xd, yd = self._distort_only(a[:, 0], a[:, 1])
        return np.stack([self.fx * xd + self.cx, self.fy * yd + self.cy], axis=-1)

    def undistort(self, uv: ArrayLike) -> FloatArray:
        """Raw pixel coordinates (N, 2) -> normalized undistorted coordinates (N, 2).

        Inverts the distortion by damped Newton (Gauss-Newton on the 2x2 system for radtan, 1-D
        Newton on the ray angle for equidistant) to machine precision. Pixels with no preimage
        inside the model's monotonic range (far outside the image for strong distortion) give NaN.
        """
        a = _check_points(uv, 2, "PinholeCamera.undistort")
        xd = (a[:, 0] - self.cx) / self.fx
        yd = (a[:, 1] - self.cy) / self.fy
        if self.distortion == "none":
            return np.stack([xd, yd], axis=-1)
        if self.distortion == "equidistant":
            return self._undistort_equidistant(xd, yd)
        return self._undistort_radtan(xd, yd)

    def _clamp_to_range(self, x: FloatArray) -> FloatArray:
        """Pull normalized points radially inside the monotonic range (Newton must not leave it)."""
        lim = self.max_radius2 * (1.0 - 1e-9)
        if not math.isfinite(lim):
            return x
        r2 = np.einsum("ni,ni->n", x, x)
        far = r2 > lim
        if np.any(far):
            x[far] *= np.sqrt(lim / r2[far])[:, None]
        return x

    def _undistort_radtan(self, xd: FloatArray, yd: FloatArray) -> FloatArray:
        target = np.stack([xd, yd], axis=-1)
        x = self._clamp_to_range(target.copy())
        fx, fy, J = self._distort_n(x[:, 0], x[:, 1])
        res = np.stack([fx, fy], axis=-1) - target
        err = np.einsum("ni,ni->n", res, res)
        active = err > _UNDISTORT_TOL**2
        for _ in range(_UNDISTORT_MAX_ITER):
            if not np.any(active):
                break
            idx = np.flatnonzero(active)
            Ja = J[idx]
            det = Ja[:, 0, 0] * Ja[:, 1, 1] - Ja[:, 0, 1] * Ja[:, 1, 0]
            det = np.where(np.abs(det) < 1e-300, 1e-300, det)
            ra = res[idx]
            step = np.stack(
                [
                    (Ja[:, 1, 1] * ra[:, 0] - Ja[:, 0, 1] * ra[:, 1]) / det,
                    (-Ja[:, 1, 0] * ra[:, 0] + Ja[:, 0, 0] * ra[:, 1]) / det,
                ],
                axis=-1,
            )
            alpha = np.ones(idx.size)
            xa = x[idx]
            for _ls in range(30):  # backtracking: accept the first step that does not increase |res|
                cand = self._clamp_to_range(xa - alpha[:, None] * step)
                cx_, cy_, cJ = self._distort_n(cand[:, 0], cand[:, 1])
                cres = np.stack([cx_, cy_], axis=-1) - target[idx]
                cerr = np.einsum("ni,ni->n", cres, cres)
                worse = ~(cerr <= err[idx])
                if not np.any(worse):
                    break
                alpha = np.where(worse, 0.5 * alpha, alpha)
            moved = ~worse
            sel = idx[moved]
            x[sel] = cand[moved]
            res[sel] = cres[moved]
            J[sel] = cJ[moved]
            err[sel] = cerr[moved]
            # converged, or stuck (no decreasing step): stop iterating these points
            done = (
                (cerr <= _UNDISTORT_TOL**2) | worse | (np.max(np.abs(alpha[:, None] * step), axis=1) < 1e-16)
            )
            active[idx[done]] = False
        bad = (err > _UNDISTORT_FAIL**2) | ~self._in_range(x[:, 0], x[:, 1])
        x[bad] = np.nan
        return x

    def _undistort_equidistant(self, xd: FloatArray, yd: FloatArray) -> FloatArray:
        k1, k2, k3, k4 = self.dist_coeffs
        th_d = np.hypot(xd, yd)
        th_max = self.max_theta

        def f(t: FloatArray) -> tuple[FloatArray, FloatArray]:
            t2 = t * t
            val = t * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            der = 1.0 + t2 * (3.0 * k1 + t2 * (5.0 * k2 + t2 * (7.0 * k3 + t2 * 9.0 * k4)))
            return val, der

        th_d_max = float(f(np.array([th_max]))[0][0])
        reachable = th_d < th_d_max if th_max < math.pi / 2 else np.ones_like(th_d, dtype=bool)
        # Newton on theta in [0, th_max], bisection-safeguarded: the map is increasing there.
        lo = np.zeros_like(th_d)
        hi = np.full_like(th_d, th_max)
        th = np.clip(th_d, 0.0, th_max)
        for _ in range(_UNDISTORT_MAX_ITER):
            val, der = f(th)
            g = val - th_d
            lo = np.where(g < 0.0, th, lo)
            hi = np.where(g > 0.0, th, hi)
            new = th - g / np.where(der > 1e-12, der, 1e-12)
            outside = (new <= lo) | (new >= hi) | ~np.isfinite(new)
            new = np.where(outside, 0.5 * (lo + hi), new)
            delta = np.abs(new - th)
            th = new
            if float(np.max(delta, initial=0.0)) < 1e-15:
                break
        small = th_d < 1e-12
        scale = np.where(small, 1.0, np.tan(np.minimum(th, np.pi / 2 - 1e-12)) / np.where(small, 1.0, th_d))
        out = np.stack([xd * scale, yd * scale], axis=-1)
        bad = ~reachable | (th >= np.pi / 2)
        out[bad] = np.nan
        return out

    # --------------------------------------------------------------------------- projection

    def _project(
        self, p_c: ArrayLike, what: str, jac: bool
    ) -> tuple[FloatArray, FloatArray | None, BoolArray]:
        p = _check_points(p_c, 3, what)
        z = p[:, 2]
        front = z > MIN_DEPTH
        zs = np.where(front, z, 1.0)
        inv_z = 1.0 / zs
        x = p[:, 0] * inv_z
        y = p[:, 1] * inv_z
        xd, yd, Jd = self._distort(x, y, jac)
        uv = np.empty((p.shape[0], 2))
        uv[:, 0] = self.fx * xd + self.cx
        uv[:, 1] = self.fy * yd + self.cy
        valid = front & self._in_range(x, y)
        uv[~front] = np.nan
        J_uv_p: FloatArray | None = None
        if jac:
            assert Jd is not None
            # d xn / d p = [[1/z, 0, -x/z], [0, 1/z, -y/z]]
            Jn = np.zeros((p.shape[0], 2, 3))
            Jn[:, 0, 0] = inv_z
            Jn[:, 1, 1] = inv_z
            Jn[:, 0, 2] = -x * inv_z
            Jn[:, 1, 2] = -y * inv_z
            J_uv_p = np.einsum("nij,njk->nik", Jd, Jn)
            J_uv_p[:, 0, :] *= self.fx
            J_uv_p[:, 1, :] *= self.fy
            J_uv_p[~front] = np.nan
        return uv, J_uv_p, valid

    def project(self, p_c: ArrayLike) -> tuple[FloatArray, BoolArray]:
        """Points in the camera frame (N, 3) -> raw pixels (N, 2) and ``valid`` (N,).

        ``valid``: ``z > 1e-6`` and inside the monotonic range of the distortion; this is not an
        image-bounds check (see :meth:`in_image`). Rows with ``z <= 1e-6`` are NaN.
        """
        uv, _, valid = self._project(p_c, "PinholeCamera.project", jac=False)
        return uv, valid

    def project_with_jacobian(self, p_c: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Like :meth:`project`, plus the analytic Jacobian ``d uv / d p_c`` (N, 2, 3) in px/m."""
        uv, J, valid = self._project(p_c, "PinholeCamera.project_with_jacobian", jac=True)
        assert J is not None
        return uv, J, valid

    def project_with_jacobians(
        self, p_c: ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray, BoolArray]:
        """Like :meth:`project`, plus ``d uv / d p_c`` (N, 2, 3) and the Jacobian in the intrinsics
        ``d uv / d params`` (N, 2, 4 + len(dist_coeffs)), columns :attr:`param_names`."""
        p = _check_points(p_c, 3, "PinholeCamera.project_with_jacobians")
        uv, J, valid = self._project(p, "PinholeCamera.project_with_jacobians", jac=True)
        assert J is not None
        front = p[:, 2] > MIN_DEPTH
        zs = np.where(front, p[:, 2], 1.0)
        x, y = p[:, 0] / zs, p[:, 1] / zs
        xd, yd = distort(self.distortion, self.dist_coeffs, x, y)
        Jk = np.zeros((p.shape[0], 2, 4 + len(self.dist_coeffs)))
        Jk[:, 0, 0], Jk[:, 1, 1] = xd, yd
        Jk[:, 0, 2], Jk[:, 1, 3] = 1.0, 1.0
        Jc = coeff_jacobian(self.distortion, self.dist_coeffs, x, y)
        Jk[:, 0, 4:] = self.fx * Jc[:, 0]
        Jk[:, 1, 4:] = self.fy * Jc[:, 1]
        Jk[~front] = np.nan
        return uv, J, Jk, valid

    def unproject(self, uv: ArrayLike, *, unit: bool = False) -> FloatArray:
        """Raw pixels (N, 2) -> rays in the camera frame (N, 3): ``[x, y, 1]`` or, with
        ``unit=True``, unit bearing vectors. Pixels without a preimage give NaN rows."""
        xn = self.undistort(uv)
        rays = np.concatenate([xn, np.ones((xn.shape[0], 1))], axis=1)
        rays[np.isnan(xn).any(axis=1)] = np.nan
        if unit:
            rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        return rays

    def in_image(self, uv: ArrayLike, margin: float = 0.0) -> BoolArray:
        """Whether pixels (N, 2) lie in the image, ``margin`` pixels inside its border.

        Pixel centres are integers, so the image covers ``-0.5 <= u <= width - 0.5`` and
        ``-0.5 <= v <= height - 0.5``. Non-finite pixels are outside.
        """
        a = np.asarray(uv, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 2:
            raise GeometryError(f"PinholeCamera.in_image: expected an array of shape (N, 2), got {a.shape}")
        m = float(margin)
        if not math.isfinite(m):
            raise GeometryError(f"PinholeCamera.in_image: margin must be finite, got {margin!r}")
        with np.errstate(invalid="ignore"):
            return np.asarray(
                (a[:, 0] >= -0.5 + m)
                & (a[:, 0] <= self.width - 0.5 - m)
                & (a[:, 1] >= -0.5 + m)
                & (a[:, 1] <= self.height - 0.5 - m),
                dtype=bool,
            )
