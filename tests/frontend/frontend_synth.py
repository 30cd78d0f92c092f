"""Synthetic images with exactly known geometry for the frontend tests (not a test module).

``render_tag``: an area-sampled (supersampled) rendering of an AprilTag bitmap through a
homography, with pixel centres at integer coordinates (OpenCV convention), so that the true
corners of the black square are known to far below 0.1 px.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray


def load_tag_bitmap(bitmaps: Path, family: str, tag_id: int) -> NDArray[np.uint8]:
    """The official bitmap (cells x cells, one pixel per cell, white border included)."""
    prefix = {"tag36h11": "tag36_11", "tag25h9": "tag25_09"}[family]
    path = bitmaps / family / f"{prefix}_{tag_id:05d}.png"
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    assert img is not None, path
    return img


def tag_homography(
    cells: int, centre_uv: tuple[float, float], size_px: float, angle_rad: float, tilt: float = 0.0
) -> NDArray[np.float64]:
    """H mapping bitmap coordinates (x right, y down; cell (r, c) covers [c, c+1) x [r, r+1)) to
    image pixels (OpenCV convention). The black square (cells 1 .. cells-1) spans ``size_px``;
    ``angle_rad`` rotates the tag in the image (counter-clockwise as seen on screen, y down);
    ``tilt`` adds a projective component (perspective foreshortening)."""
    s = size_px / (cells - 2)
    c0 = cells / 2.0
    A = np.array([[s, 0.0, -s * c0], [0.0, s, -s * c0], [0.0, 0.0, 1.0]])
    ca, sa = np.cos(-angle_rad), np.sin(-angle_rad)
    R = np.array([[ca, -sa, 0.0], [sa, ca, 0.0], [0.0, 0.0, 1.0]])
    P = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [tilt / size_px, 0.3 * tilt / size_px, 1.0]])
    T = np.array([[1.0, 0.0, centre_uv[0]], [0.0, 1.0, centre_uv[1]], [0.0, 0.0, 1.0]])
    return T @ P @ R @ A


def apply_h(H: NDArray[np.float64], xy: NDArray[np.float64]) -> NDArray[np.float64]:
    p = np.c_[xy, np.ones(len(xy))] @ H.T
    return p[:, :2] / p[:, 2:3]


def true_corners(H: NDArray[np.float64], cells: int) -> NDArray[np.float64]:
    """Black-square corners in the conventions' order: bottom-left, bottom-right, top-right,
    top-left of the upright bitmap (bitmap y points down, so 'bottom' is y = cells - 1)."""
    lo, hi = 1.0, float(cells - 1)
    return apply_h(H, np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]]))


def render_tag(
    bitmap: NDArray[np.uint8],
    H: NDArray[np.float64],
    shape: tuple[int, int],
    background: int = 255,
    supersample: int = 8,
) -> NDArray[np.uint8]:
    """Area-sampled rendering: each pixel (r, c) averages ``supersample**2`` samples spread over
    its square [c - 0.5, c + 0.5] x [r - 0.5, r + 0.5], each looked up in the bitmap through H^-1."""
    h, w = shape
    n = supersample
    off = (np.arange(n) + 0.5) / n - 0.5
    cells = bitmap.shape[0]
    # Only the tag's bounding box needs supersampling.
    box = apply_h(H, np.array([[0.0, 0.0], [cells, 0.0], [cells, cells], [0.0, cells]], dtype=float))
    c0 = max(int(np.floor(box[:, 0].min())) - 1, 0)
    c1 = min(int(np.ceil(box[:, 0].max())) + 2, w)
    r0 = max(int(np.floor(box[:, 1].min())) - 1, 0)
    r1 = min(int(np.ceil(box[:, 1].max())) + 2, h)
    out = np.full((h, w), float(background))
    cc, rr = np.meshgrid(np.arange(c0, c1, dtype=float), np.arange(r0, r1, dtype=float))
    su = (cc[..., None, None] + off[None, None, None, :]).repeat(n, axis=2)
    sv = (rr[..., None, None] + off[None, None, :, None]).repeat(n, axis=3)
    Hi = np.linalg.inv(H)
    X = Hi[0, 0] * su + Hi[0, 1] * sv + Hi[0, 2]
    Y = Hi[1, 0] * su + Hi[1, 1] * sv + Hi[1, 2]
    Z = Hi[2, 0] * su + Hi[2, 1] * sv + Hi[2, 2]
    bx, by = X / Z, Y / Z
    inside = (bx >= 0) & (bx < cells) & (by >= 0) & (by < cells)
    ix = np.clip(np.floor(bx).astype(int), 0, cells - 1)
    iy = np.clip(np.floor(by).astype(int), 0, cells - 1)
    val = np.where(inside, bitmap[iy, ix].astype(float), float(background))
    out[r0:r1, c0:c1] = val.mean(axis=(2, 3))
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def euroc_frontend_frames(
    frames_dir: Path, micro_dir: Path
) -> tuple[list[int], list[Path], list[Path], object, object, NDArray[np.float64]]:
    """The 10 moving EuRoC V1_01 stereo pairs: times, cam0/cam1 files, the two calibrations
    (from the micro set's sensor.yaml) and T_w_b (10, 4, 4) interpolated from the ground truth
    (which covers the whole run, these times included)."""
    from tagvio.geometry.lie import interpolate_poses, quat_wxyz_to_matrix
    from tagvio.io.calibration import read_euroc_camera

    mav = micro_dir / "mav0"
    cam0 = read_euroc_camera(mav / "cam0" / "sensor.yaml")
    cam1 = read_euroc_camera(mav / "cam1" / "sensor.yaml")
    files0 = sorted((frames_dir / "cam0").glob("*.jpg"))
    files1 = [frames_dir / "cam1" / f.name for f in files0]
    times = [int(f.stem) for f in files0]
    gt = np.loadtxt(mav / "state_groundtruth_estimate0" / "data.csv", delimiter=",", comments="#")
    csv = mav / "state_groundtruth_estimate0" / "data.csv"
    t_gt = np.loadtxt(csv, delimiter=",", comments="#", usecols=0, dtype=np.int64)
    T_gt = np.tile(np.eye(4), (gt.shape[0], 1, 1))
    T_gt[:, :3, :3] = quat_wxyz_to_matrix(gt[:, 4:8])
    T_gt[:, :3, 3] = gt[:, 1:4]
    T_w_b = interpolate_poses(np.asarray(times, dtype=np.int64), t_gt, T_gt)
    return times, files0, files1, cam0, cam1, T_w_b


def textured_image(
    shape: tuple[int, int] = (480, 752), seed: int = 0, blur: float = 2.0
) -> NDArray[np.uint8]:
    """Smooth random texture with corners everywhere (blurred noise, stretched to 20..235)."""
    rng = np.random.default_rng(seed)
    noise = rng.normal(size=shape).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), blur)
    img = (img - img.min()) / (img.max() - img.min())
    return np.asarray(20 + 215 * img, dtype=np.uint8)


def shift_image(img: NDArray[np.uint8], du: float, dv: float) -> NDArray[np.uint8]:
    """The image content moved by (du, dv) pixels (bicubic): a point at uv appears at uv + d."""
    M = np.array([[1.0, 0.0, du], [0.0, 1.0, dv]])
    return cv2.warpAffine(
        img, M, (img.shape[1], img.shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
    )
