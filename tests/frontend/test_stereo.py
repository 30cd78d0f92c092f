"""Stereo matching along epipolar lines on the real EuRoC pairs, checked against the temporal
triangulation with ground-truth poses."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from frontend_synth import euroc_frontend_frames

from conftest import shared_dataset
from tagvio.frontend.stereo import stereo_match, stereo_points
from tagvio.frontend.visual import VisualFrontend
from tagvio.geometry.lie import se3_apply, se3_inv
from tagvio.mapping.map import Map


@pytest.fixture(scope="module")
def euroc() -> tuple:
    return euroc_frontend_frames(
        shared_dataset("euroc_V1_01_frontend_jpg"), shared_dataset("euroc_V1_01_micro")
    )


def test_stereo_pairs_match_and_triangulate_with_subpixel_error(euroc: tuple) -> None:
    _, files0, files1, cam0, cam1, _ = euroc
    T_c0_c1 = se3_inv(cam0.T_b_c) @ cam1.T_b_c
    assert abs(np.linalg.norm(T_c0_c1[:3, 3]) - 0.110) < 0.001  # EuRoC's 11 cm baseline
    for f0, f1 in list(zip(files0, files1))[::3]:
        a = cv2.imread(str(f0), cv2.IMREAD_GRAYSCALE)
        b = cv2.imread(str(f1), cv2.IMREAD_GRAYSCALE)
        m = stereo_match(a, b, cam0.camera, cam1.camera, T_c0_c1)
        pts = stereo_points(m, np.eye(4), T_c0_c1, cam0.camera.fx)
        ok = pts.ok
        assert len(m) >= 90 and ok.sum() >= 0.95 * len(m), (f0.name, len(m), dict(pts.counts))
        assert np.median(pts.max_reproj_px[ok]) < 0.5
        depth = pts.p_w_l[ok, 2]
        assert 0.5 < np.median(depth) < 6.0  # the Vicon room


def test_stereo_depth_agrees_with_temporal_triangulation_from_ground_truth(euroc: tuple) -> None:
    times, files0, files1, cam0, cam1, T_w_b = euroc
    T_c0_c1 = se3_inv(cam0.T_b_c) @ cam1.T_b_c
    m = Map()
    fe = VisualFrontend(cam0.camera, "cam0", m)
    first = None
    for k, (t, f) in enumerate(zip(times, files0)):
        r = fe.process(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), t, T_w_b[k] @ cam0.T_b_c)
        first = r if first is None else first
    assert first is not None
    a = cv2.imread(str(files0[0]), cv2.IMREAD_GRAYSCALE)
    b = cv2.imread(str(files1[0]), cv2.IMREAD_GRAYSCALE)
    sm = stereo_match(a, b, cam0.camera, cam1.camera, T_c0_c1)
    sp = stereo_points(sm, np.eye(4), T_c0_c1, cam0.camera.fx)
    T_c_w = se3_inv(T_w_b[0] @ cam0.T_b_c)
    rel = []
    for p in m.points():
        if p.p_w_l is None or p.observations[0].t_ns != times[0]:
            continue
        d = np.linalg.norm(sm.uv_a - p.observations[0].uv, axis=1)
        j = int(np.argmin(d))
        if d[j] < 1.0 and sp.ok[j]:
            z_temporal = se3_apply(T_c_w, p.p_w_l[None])[0, 2]
            rel.append(sp.p_w_l[j, 2] / z_temporal - 1.0)
    r = np.array(rel)
    assert r.size >= 50
    # two independent depth estimates (11 cm stereo baseline vs ~0.2 m of ground-truth motion)
    assert abs(np.median(r)) < 0.05 and np.percentile(np.abs(r), 75) < 0.12
