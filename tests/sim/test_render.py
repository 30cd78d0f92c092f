"""Rendering: tag corners land on the true projection, occlusion is correct, images are deterministic."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from tagvio.frontend.tags import TagDetector
from tagvio.sim import generate, load_scenario
from tagvio.sim.recording import Recording

PINHOLE = {"cameras": [{"preset": "euroc_cam0", "distortion_model": "none", "distortion_coefficients": []}]}


@pytest.fixture(scope="module")
def detector() -> TagDetector:
    return TagDetector(families=("tag36h11", "tag25h9"))


def _corner_errors(
    rec: Recording, camera: str, detector: TagDetector, n_frames: int
) -> tuple[NDArray[np.float64], int, int]:
    """Per-corner rows (error px, tag size px, distance from the principal point px) of the tags
    detected in ``n_frames`` frames with tags in view, spread over the recording; and the number
    of true tags of at least 20 px missed / expected."""
    ft = rec.frame_times_ns[camera]
    cam = rec.rig.camera(camera).camera
    with_tags = [k for k, m in enumerate(rec.tag_detections[camera]) if m.detections]
    frames = [with_tags[i] for i in np.linspace(0, len(with_tags) - 1, n_frames).astype(int)]
    rows: list[tuple[float, float, float]] = []
    missed = expected = 0
    for k in frames:
        img = rec.render(camera, int(ft[k]))
        truth = {(d.family, d.tag_id): d.corners for d in rec.tag_detections[camera][k].detections}
        got = {(d.family, d.tag_id): d.corners for d in detector.detect(img, int(ft[k]), camera).detections}
        for key, c in truth.items():
            size = float(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1).min())
            expected += size >= 20
            if key not in got:
                missed += size >= 20
                continue
            err = np.linalg.norm(got[key] - c, axis=1)
            rad = np.linalg.norm(c - [cam.cx, cam.cy], axis=1)
            rows.extend((float(e), size, float(r)) for e, r in zip(err, rad))
    return np.asarray(rows), missed, expected


@pytest.mark.parametrize(
    ("name", "camera", "overrides"),
    [
        ("default", "cam0", PINHOLE),
        ("default", "cam0", {}),
        ("stereo", "cam1", {}),
        ("tags-sparse", "cam0", {}),
        ("fast", "cam0", {"render.blur_samples": 1}),
        ("long", "cam0", {"duration_s": 60.0}),
    ],
    ids=["default-pinhole", "default", "stereo-cam1", "tags-sparse", "fast-unblurred", "long"],
)
def test_detected_tag_corners_land_on_the_true_projection(
    name: str, camera: str, overrides: dict[str, Any], detector: TagDetector
) -> None:
    rec = generate(load_scenario(name, overrides={"detections.pixel_sigma": 0.0, **overrides}), seed=1)
    rows, missed, expected = _corner_errors(rec, camera, detector, 8)
    err, size, rad = rows.T
    assert len(err) >= 40
    assert missed <= 0.05 * expected
    # Corners of detected tags land within 0.3 px of the true projection (OpenCV convention), for
    # tags of at least 20 px away from the image corners; there, on the radial-tangential camera,
    # the detector's straight-edge fit of curved edges adds up to ~0.5 px (seen on 40 px tags at
    # 430 px from the centre), which is the detector's error, not the renderer's.
    good = (size >= 20) & (rad < 300)
    assert good.sum() >= 20
    assert err[good].max() < 0.3, err[good].max()
    assert np.percentile(err, 95) < 0.3
    assert float(np.median(err)) < 0.15


def test_motion_blurred_tags_smear_around_the_mid_exposure_projection(detector: TagDetector) -> None:
    """With blur (fast: up to ~9 px of smear in 5 ms at 230 deg/s) the detector's corners scatter
    over the smear (its edge refinement has no unique maximum on a ramp), around the mid-exposure
    projection."""
    rec = generate(load_scenario("fast", overrides={"detections.pixel_sigma": 0.0}), seed=1)
    rows, missed, expected = _corner_errors(rec, "cam0", detector, 8)
    err = rows[:, 0]
    assert len(err) >= 40 and missed < expected  # blur defeats the detector only at the fastest moments
    assert float(np.median(err)) < 0.3
    assert err.max() < 2.0


def test_rendered_tag_edges_are_exact(detector: TagDetector) -> None:
    """Independent of any detector: the black-square edges of a fronto-parallel tag cross the
    mid-grey level where the pinhole projection puts them (checks the -0.5 px pixel convention)."""
    body = {
        "cameras": [{"preset": "euroc_cam0", "distortion_model": "none", "distortion_coefficients": []}],
        "render.noise_sigma": 0.0,
        "render.psf_sigma_px": 0.0,
        "render.vignetting": 0.0,
        "render.gain_amplitude": 0.0,
        "trajectory": {"static_s": 10.0, "x": 0.0, "y": 1.5, "z": 1.3, "yaw_deg": 90.0},
        "world": {
            "grids": [],
            "boxes": [],
            "tags": [
                {"family": "tag36h11", "id": 5, "size": 0.3, "plane": "wall_north", "center": [4.03, 1.27]}
            ],
        },
    }
    rec = generate(load_scenario("default", overrides=body), duration_s=0.5)
    cam = rec.rig.cameras[0]
    t = int(rec.frame_times_ns["cam0"][0])
    img = rec.render("cam0", t, noise=False).astype(float)
    T_c_w = np.linalg.inv(rec.pose_at(t) @ cam.T_b_c)
    tag = rec.tag_map.tags[0]
    uv, _ = cam.camera.project(tag.corners_m() @ T_c_w[:3, :3].T + T_c_w[:3, 3])
    # The camera is not exactly fronto-parallel (T_b_c), so use rows/columns near the middle.
    left = 0.5 * (uv[0, 0] + uv[3, 0])
    right = 0.5 * (uv[1, 0] + uv[2, 0])
    top = 0.5 * (uv[2, 1] + uv[3, 1])
    v_mid = round(0.5 * (uv[0, 1] + uv[2, 1]))
    u_mid = round(0.5 * (uv[0, 0] + uv[2, 0]))
    white, black = 0.93 * 255, 0.05 * 255
    level = 0.5 * (white + black)

    def crossing(profile: NDArray[np.float64], start: int, step: int) -> float:
        i = start
        while (profile[i] - level) * (profile[i + step] - level) > 0:
            i += step
        return i + step * (profile[i] - level) / (profile[i] - profile[i + step])

    cell_px = (right - left) / 8
    row = img[v_mid]
    col = img[:, u_mid]
    # Walk from the white border (half a cell outside) inwards to the first crossing.
    u_left = crossing(row, int(left - 0.5 * cell_px), +1)
    u_right = crossing(row, int(right + 0.5 * cell_px), -1)
    v_top = crossing(col, int(top - 0.5 * cell_px), +1)
    for got, want in ((u_left, left), (u_right, right), (v_top, top)):
        assert abs(got - want) < 0.1, (got, want)  # interpolating pixel samples of a ~1 px ramp


def test_occlusion_matches_ray_casting() -> None:
    rec = generate(load_scenario("default"), duration_s=30.0)
    cam = rec.rig.cameras[0]
    r = rec.renderer("cam0")
    uu, vv = np.meshgrid(np.arange(3, 752, 16), np.arange(3, 480, 16))
    uv = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
    rays = cam.camera.unproject(uv)
    agree = []
    seen_box = False
    for t in rec.frame_times_ns["cam0"][::100]:
        T_w_c = rec.pose_at(int(t)) @ cam.T_b_c
        index = r.plane_index(T_w_c)[uv[:, 1].astype(int), uv[:, 0].astype(int)]
        _, hit = rec.world.intersect(np.repeat(T_w_c[None, :3, 3], len(uv), axis=0), rays @ T_w_c[:3, :3].T)
        agree.append(np.mean(index == hit))
        seen_box |= any(rec.world.planes[i].name.startswith(("crate", "block")) for i in set(hit.tolist()))
    assert seen_box  # boxes in front of walls are in view, so occlusion is exercised
    assert min(agree) > 0.995, agree


def test_images_are_deterministic_per_seed_and_trackable() -> None:
    scen = load_scenario("default")
    a, b, c = (
        generate(scen, seed=4, duration_s=2.0),
        generate(scen, seed=4, duration_s=2.0),
        generate(scen, seed=5, duration_s=2.0),
    )
    t = int(a.frame_times_ns["cam0"][30])
    ia, ib, ic = a.render("cam0", t), b.render("cam0", t), c.render("cam0", t)
    assert ia.dtype == np.uint8 and ia.shape == (480, 752)
    np.testing.assert_array_equal(ia, ib)
    diff = ia.astype(float) - ic.astype(float)
    assert 0.5 < diff.std() < 4.0  # only the image noise differs (sigma 1.5 per image)
    np.testing.assert_array_equal(a.render("cam0", t, noise=False), c.render("cam0", t, noise=False))
    # The texture gives a corner detector plenty to track, spread over the image.
    pts = cv2.goodFeaturesToTrack(ia, maxCorners=400, qualityLevel=0.01, minDistance=10)
    assert pts is not None and len(pts) > 200
    assert np.ptp(pts[:, 0, 0]) > 600 and np.ptp(pts[:, 0, 1]) > 380


def test_motion_blur_and_exposure_change() -> None:
    sharp = generate(
        load_scenario("fast", overrides={"render.blur_samples": 1, "render.noise_sigma": 0.0}), duration_s=6.0
    )
    blurred = generate(load_scenario("fast", overrides={"render.noise_sigma": 0.0}), duration_s=6.0)
    t = int(sharp.frame_times_ns["cam0"][80])
    s_img, b_img = sharp.render("cam0", t), blurred.render("cam0", t)
    lap = [cv2.Laplacian(i, cv2.CV_64F).var() for i in (s_img, b_img)]
    assert lap[1] < 0.8 * lap[0]  # blur removes high frequencies
    bright = generate(
        load_scenario("default", overrides={"render.gain": 1.2, "render.noise_sigma": 0.0}), duration_s=1.0
    )
    dark = generate(load_scenario("default", overrides={"render.noise_sigma": 0.0}), duration_s=1.0)
    t0 = int(dark.frame_times_ns["cam0"][0])
    ratio = bright.render("cam0", t0).mean() / dark.render("cam0", t0).mean()
    assert 1.15 < ratio < 1.21


def test_texture_landmarks_are_corners_in_the_image() -> None:
    rec = generate(load_scenario("default", overrides={"render.noise_sigma": 0.0}), duration_s=6.0)
    cam = rec.rig.cameras[0]
    t = int(rec.frame_times_ns["cam0"][100])
    T_w_c = rec.pose_at(t) @ cam.T_b_c
    T_c_w = np.linalg.inv(T_w_c)
    uv, ok = cam.camera.project(rec.landmarks_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])
    ok &= cam.camera.in_image(uv, margin=8)
    origins = np.repeat(T_w_c[None, :3, 3], ok.sum(), axis=0)
    s, _ = rec.world.intersect(origins, rec.landmarks_w[ok] - origins)
    visible = np.flatnonzero(ok)[s > 0.999]  # not hidden behind a box
    assert len(visible) > 100
    img = rec.render("cam0", t)
    eig = cv2.dilate(cv2.cornerMinEigenVal(img, 5), np.ones((3, 3)))
    at = eig[np.rint(uv[visible, 1]).astype(int), np.rint(uv[visible, 0]).astype(int)]
    assert np.mean(at > np.percentile(eig, 90)) > 0.45  # random pixels: 0.1 (some corners are small, far)
    pts = uv[visible].astype(np.float32).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    refined = cv2.cornerSubPix(img, pts.copy(), (4, 4), (-1, -1), crit).reshape(-1, 2)
    assert float(np.median(np.linalg.norm(refined - uv[visible], axis=1))) < 0.6
