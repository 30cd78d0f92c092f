"""Per-plane rendering by inverse mapping, with correct occlusion and mip-mapped anti-aliasing.

For every pixel centre (OpenCV convention) the camera model's undistortion gives a normalized ray
``m = (x, y, 1)`` once per camera. For a plane ``o + a e_u + b e_v`` expressed in the camera frame,
``M = [e_u, e_v, o]`` maps ``(a, b, 1)`` to ``z m``, so ``h = M^-1 m = (a, b, 1) / z``: one 3x3
matrix per plane and frame gives the plane coordinates of every pixel and the inverse depth
``h_2``, which a z-buffer compares (nearest hit wins; tag decals win ties with their host plane).
Only the image rectangle that the plane's near-clipped outline covers is evaluated. Texture
sampling is trilinear (bilinear on the two mip levels around the pixel footprint), which
anti-aliases without supersampling; edges of tag cells stay unbiased because the pyramid is a box
filter aligned with the cells.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera
from tagvio.sim.spec import RenderSpec
from tagvio.sim.world import Plane, World

FloatArray = NDArray[np.float64]
F32 = NDArray[np.float32]

__all__ = ["Renderer"]

_NEAR = 0.02  # m


@dataclass(frozen=True)
class _Rays:
    x: F32  # (H, W) normalized undistorted coordinates of the pixel centres
    y: F32
    row_min: FloatArray  # (H,) min / max of y over each row
    row_max: FloatArray
    col_min: FloatArray  # (W,) min / max of x over each column
    col_max: FloatArray
    vignette: F32  # (H, W) relative brightness
    log2_step: F32  # (H, W) log2 of the pixel's angular size term s * |m|^0.5 (see _sample)


@lru_cache(maxsize=8)
def _camera_rays(camera: PinholeCamera, vignetting: float) -> _Rays:
    h, w = camera.height, camera.width
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    xn = camera.undistort(np.stack([uu.ravel(), vv.ravel()], axis=1))
    x = xn[:, 0].reshape(h, w)
    y = xn[:, 1].reshape(h, w)
    r2 = ((uu - camera.cx) / (0.5 * w)) ** 2 + ((vv - camera.cy) / (0.5 * w)) ** 2
    vig = (1.0 - vignetting * np.clip(r2 / 1.6, 0.0, 1.0)).astype(np.float32)
    # Normalized-plane step per pixel (includes the distortion's local magnification).
    step = np.sqrt(np.abs(np.gradient(x, axis=1)) * np.abs(np.gradient(y, axis=0)))
    log2_step = np.log2(step * (1.0 + x**2 + y**2) ** 0.25).astype(np.float32)
    return _Rays(
        x.astype(np.float32),
        y.astype(np.float32),
        y.min(axis=1),
        y.max(axis=1),
        x.min(axis=0),
        x.max(axis=0),
        vig,
        log2_step,
    )


def _clip_near(pts_c: FloatArray) -> FloatArray:
    """Clip a convex polygon (K, 3) in the camera frame against z >= near (Sutherland-Hodgman)."""
    out: list[FloatArray] = []
    k = pts_c.shape[0]
    for i in range(k):
        p, q = pts_c[i], pts_c[(i + 1) % k]
        pin, qin = p[2] >= _NEAR, q[2] >= _NEAR
        if pin:
            out.append(p)
        if pin != qin:
            s = (_NEAR - p[2]) / (q[2] - p[2])
            out.append(p + s * (q - p))
    return np.asarray(out).reshape(-1, 3)


@dataclass(frozen=True)
class _Job:
    """One plane's z-buffer pass: plane index, image crop, plane coordinates (m), inverse depth."""

    plane: int
    crop: tuple[slice, slice]
    a: F32
    b: F32
    h2: F32
    distance: float  # camera to plane (m)


class Renderer:
    """Renders the world seen by one camera; ``radiance`` is linear in [0, 1] before gain and noise."""

    def __init__(self, world: World, camera: PinholeCamera, spec: RenderSpec) -> None:
        self.world = world
        self.camera = camera
        self.spec = spec
        self._rays = _camera_rays(camera, spec.vignetting)

    def _crop(self, plane: Plane, R_c_w: FloatArray, p_w_c: FloatArray) -> tuple[slice, slice] | None:
        pts = (plane.corners_w() - p_w_c) @ R_c_w.T
        poly = _clip_near(pts)
        if poly.shape[0] < 3:
            return None
        xn, yn = poly[:, 0] / poly[:, 2], poly[:, 1] / poly[:, 2]
        r = self._rays
        eps = 1e-4
        rows = np.nonzero((r.row_max >= yn.min() - eps) & (r.row_min <= yn.max() + eps))[0]
        cols = np.nonzero((r.col_max >= xn.min() - eps) & (r.col_min <= xn.max() + eps))[0]
        if rows.size == 0 or cols.size == 0:
            return None
        return slice(int(rows[0]), int(rows[-1]) + 1), slice(int(cols[0]), int(cols[-1]) + 1)

    @staticmethod
    def _homography(plane: Plane, R_c_w: FloatArray, p_w_c: FloatArray) -> FloatArray | None:
        M = np.stack([R_c_w @ plane.e_u, R_c_w @ plane.e_v, R_c_w @ (plane.origin - p_w_c)], axis=1)
        if abs(np.linalg.det(M)) < 1e-12:
            return None
        return np.asarray(np.linalg.inv(M), dtype=np.float64)

    def _zbuffer(self, T_w_c: FloatArray) -> tuple[NDArray[np.int32], list[_Job]]:
        r = self._rays
        H, W = self.camera.height, self.camera.width
        R_c_w = T_w_c[:3, :3].T
        p_w_c = T_w_c[:3, 3]
        best = np.zeros((H, W), dtype=np.float32)  # inverse depth of the nearest hit (0: none)
        index = np.full((H, W), -1, dtype=np.int32)
        jobs: list[_Job] = []
        for k, plane in enumerate(self.world.planes):
            dist = float((p_w_c - plane.origin) @ plane.normal)
            if dist <= 1e-9:
                continue  # camera behind the plane
            crop = self._crop(plane, R_c_w, p_w_c)
            if crop is None:
                continue
            Minv = self._homography(plane, R_c_w, p_w_c)
            if Minv is None:
                continue
            Mi = Minv.astype(np.float32)
            x, y = r.x[crop], r.y[crop]
            h2 = Mi[2, 0] * x + Mi[2, 1] * y + Mi[2, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.where(h2 > 0, 1.0 / h2, 0.0).astype(np.float32)
                a = (Mi[0, 0] * x + Mi[0, 1] * y + Mi[0, 2]) * inv
                b = (Mi[1, 0] * x + Mi[1, 1] * y + Mi[1, 2]) * inv
            valid = (h2 > 0) & (a >= 0) & (a <= plane.width) & (b >= 0) & (b <= plane.height)
            bcrop = best[crop]
            closer = (h2 >= bcrop * np.float32(1.0 - 1e-5)) if plane.is_tag else (h2 > bcrop)
            upd = valid & closer
            if not upd.any():
                continue
            bcrop[upd] = h2[upd]
            index[crop][upd] = k
            jobs.append(_Job(k, crop, a, b, h2, dist))
        return index, jobs

    def plane_index(self, T_w_c: FloatArray) -> NDArray[np.int32]:
        """Index into ``world.planes`` of the surface each pixel centre sees (-1: none), (H, W)."""
        return self._zbuffer(T_w_c)[0]

    def radiance(self, T_w_c: FloatArray) -> F32:
        """Rendered linear intensity (H, W) float32 in [0, 1] for camera pose T_w_c (4, 4)."""
        index, jobs = self._zbuffer(T_w_c)
        out = np.zeros((self.camera.height, self.camera.width), dtype=np.float32)
        for job in jobs:
            mask = index[job.crop] == job.plane
            if not mask.any():
                continue
            self._sample(
                self.world.planes[job.plane], job, self._rays.log2_step[job.crop], mask, out[job.crop]
            )
        return out

    @staticmethod
    def _sample(plane: Plane, job: _Job, log2_step: F32, mask: NDArray[np.bool_], out: F32) -> None:
        """Trilinear texture lookup of ``plane`` for the pixels of ``mask`` (in the job's crop), into ``out``.

        Pixel footprint on the plane (level-0 texels): a pixel of normalized size ``s`` at ray ``m``
        hitting a plane at distance ``d`` from the camera with inverse depth ``h2`` covers about
        ``s |m|^0.5 / (d h2^2)`` metres along its longer axis (the ray length over the incidence
        cosine; the |m| factors of the off-axis angle mostly cancel): ``lod = log2`` of that in texels.
        """
        rows = np.flatnonzero(mask.any(axis=1))
        cols = np.flatnonzero(mask.any(axis=0))
        r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        m = mask[r0:r1, c0:c1]
        inv_texel = np.float32(1.0 / plane.texel)
        a = job.a[r0:r1, c0:c1] * inv_texel
        b = job.b[r0:r1, c0:c1] * inv_texel
        h2 = np.maximum(job.h2[r0:r1, c0:c1], np.float32(1e-6))
        nlev = len(plane.mips)
        lod = log2_step[r0:r1, c0:c1] - 2.0 * np.log2(h2) - np.float32(np.log2(job.distance * plane.texel))
        np.clip(lod, 0.0, nlev - 1, out=lod)
        lm = lod[m]
        lmin = int(lm.min())
        lmax = min(int(lm.max()) + 1, nlev - 1)
        acc = np.zeros_like(a)
        for lev in range(lmin, lmax + 1):
            wgt = np.clip(1.0 - np.abs(lod - np.float32(lev)), 0.0, 1.0)
            sc = np.float32(0.5**lev)
            smp = cv2.remap(
                plane.mips[lev],
                a * sc - np.float32(0.5),
                b * sc - np.float32(0.5),
                interpolation=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            acc += wgt * smp
        np.copyto(out[r0:r1, c0:c1], acc, where=m)

    def image(self, poses_w_c: FloatArray, t_s: float, rng: np.random.Generator | None) -> NDArray[np.uint8]:
        """The final 8-bit image: radiance averaged over the sub-frame poses (K, 4, 4) (motion blur),
        times exposure gain and vignetting, optical blur, Gaussian noise from ``rng`` (None: none)."""
        s = self.spec
        acc = np.zeros((self.camera.height, self.camera.width), dtype=np.float32)
        for T in poses_w_c:
            acc += self.radiance(T)
        acc /= np.float32(len(poses_w_c))
        gain = s.gain * (1.0 + s.gain_amplitude * np.sin(2.0 * np.pi * s.gain_frequency_hz * t_s))
        img: NDArray[np.float32] = acc * np.float32(255.0 * gain) * self._rays.vignette
        if s.psf_sigma_px > 0:
            img = np.asarray(cv2.GaussianBlur(img, (0, 0), s.psf_sigma_px), dtype=np.float32)
        if rng is not None and s.noise_sigma > 0:
            img = img + rng.standard_normal(img.shape, dtype=np.float32) * np.float32(s.noise_sigma)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)
