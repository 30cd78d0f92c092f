"""VisualFrontend on the real moving EuRoC frames, and on bad input (black, saturated, frozen,
textureless frames): results explain what happened, nothing crashes, tracking recovers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from frontend_synth import euroc_frontend_frames, shift_image, textured_image

from conftest import shared_dataset
from tagvio.errors import DatasetError
from tagvio.frontend.messages import FRAME_STATUSES, FrontendResult
from tagvio.frontend.visual import VisualConfig, VisualFrontend
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_apply, se3_inv
from tagvio.mapping.map import Map

CAM = PinholeCamera(752, 480, 458.654, 457.296, 367.215, 248.375)
MS = 1_000_000


@pytest.fixture(scope="module")
def euroc() -> tuple:
    return euroc_frontend_frames(
        shared_dataset("euroc_V1_01_frontend_jpg"), shared_dataset("euroc_V1_01_micro")
    )


def _run(
    euroc: tuple, with_poses: bool, config: VisualConfig | None = None
) -> tuple[Map, list[FrontendResult], dict[int, np.ndarray]]:
    times, files0, _, cam0, _, T_w_b = euroc
    m = Map()
    fe = VisualFrontend(cam0.camera, "cam0", m, config)
    poses = {t: T_w_b[k] @ cam0.T_b_c for k, t in enumerate(times)}
    out = []
    for t, f in zip(times, files0):
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        out.append(fe.process(img, t, poses[t] if with_poses else None))
    return m, out, poses


def test_euroc_tracks_and_triangulates_with_ground_truth_poses(euroc: tuple) -> None:
    m, res, poses = _run(euroc, with_poses=True)
    cam = euroc[3].camera
    assert [r.status for r in res] == ["first_frame"] + ["ok"] * 9
    n_tracked = [len(r) for r in res]
    assert min(n_tracked) >= 150, n_tracked
    first_ids = set(res[0].point_ids.tolist())
    survived = first_ids & set(res[-1].point_ids.tolist())
    assert len(survived) >= 0.6 * len(first_ids)  # 0.45 s of real motion
    assert res[0].is_keyframe and sum(r.is_keyframe for r in res) >= 2
    assert res[-1].has_position.sum() >= 120
    # triangulated points reproject onto every observation with the ground-truth poses
    e = _reprojection_errors(m, cam, poses)
    assert e.size > 1000 and np.median(e) < 0.5 and np.percentile(e, 90) < 1.5
    counts = m.removal_counts
    assert counts["lost"] + counts["outlier"] == len(first_ids) + sum(len(r.new_ids) for r in res[1:]) - len(
        m
    )


def _reprojection_errors(m: Map, cam: PinholeCamera, poses: dict[int, np.ndarray]) -> np.ndarray:
    errs = []
    for p in m.points():
        if p.p_w_l is None:
            continue
        for o in p.observations:
            uv, _ = cam.project(se3_apply(se3_inv(poses[o.t_ns]), p.p_w_l[None]))
            errs.append(float(np.linalg.norm(uv[0] - o.uv)))
    return np.array(errs)


def test_euroc_projection_matcher_refinds_map_points(euroc: tuple) -> None:
    m, res, poses = _run(euroc, with_poses=True, config=VisualConfig(matcher="projection"))
    matched = [r.counts.get("matched_projection", 0) for r in res]
    lost = [r.counts.get("lost_projection", 0) for r in res]
    assert sum(matched) >= 200 and sum(matched) >= 2.5 * sum(lost), (matched, lost)
    assert sum(r.counts.get("refound_projection", 0) for r in res) >= 10  # lost points re-found
    e = _reprojection_errors(m, euroc[3].camera, poses)
    assert np.median(e) < 0.5 and np.percentile(e, 90) < 2.0


def test_euroc_without_poses_tracks_in_2d_only(euroc: tuple) -> None:
    m, res, _ = _run(euroc, with_poses=False)
    assert min(len(r) for r in res) >= 150
    assert not any(r.has_position.any() for r in res)
    assert m.state_counts()["triangulated"] == 0


def test_deterministic_run_after_run(euroc: tuple) -> None:
    _, a, _ = _run(euroc, with_poses=True)
    _, b, _ = _run(euroc, with_poses=True)
    for ra, rb in zip(a, b):
        assert np.array_equal(ra.point_ids, rb.point_ids) and np.array_equal(ra.uv, rb.uv)


def _synthetic_sequence() -> list[np.ndarray]:
    base = textured_image(seed=11)
    return [shift_image(base, 1.5 * k, 0.5 * k) for k in range(6)]


def test_bad_frames_are_skipped_and_tracking_resumes() -> None:
    frames = _synthetic_sequence()
    black = np.zeros_like(frames[0])
    white = np.full_like(frames[0], 255)
    flat = np.full_like(frames[0], 120)
    fe = VisualFrontend(CAM, "cam0", Map())
    seq = [frames[0], frames[1], black, frames[2], white, frames[3], frames[3], flat, frames[4]]
    res = [fe.process(img, (k + 1) * 50 * MS) for k, img in enumerate(seq)]
    st = [r.status for r in res]
    assert st == [
        "first_frame",
        "ok",
        "black_frame",
        "ok",
        "saturated_frame",
        "ok",
        "frozen_frame",
        "no_texture",
        "ok",
    ]
    assert all(s in FRAME_STATUSES for s in st)
    for r in (res[2], res[4], res[6], res[7]):
        assert len(r) == 0 and r.counts["tracks_kept"] > 100 and r.counts[r.status] == 1
    # the tracks survive the bad frames: most ids of frame 1 are still tracked at the end
    assert len(set(res[1].point_ids.tolist()) & set(res[-1].point_ids.tolist())) > 0.8 * len(res[1])
    assert fe.totals["status_black_frame"] == 1 and fe.totals["status_ok"] == 4


def test_textureless_start_then_texture_returns() -> None:
    fe = VisualFrontend(CAM, "cam0", Map())
    flat = np.full((480, 752), 90, np.uint8)
    gentle = np.tile(np.linspace(80, 100, 752).astype(np.uint8), (480, 1))  # a gradient, no corners
    r0 = fe.process(flat, 1)
    r1 = fe.process(gentle, 2)
    assert r0.status == "no_texture" and len(r0) == 0
    assert r1.status in ("first_frame", "no_texture") and len(r1) == 0
    frames = _synthetic_sequence()
    r2 = fe.process(frames[0], 3)
    r3 = fe.process(frames[1], 4)
    assert len(r2) > 100 and r3.status == "ok" and len(r3) > 100


def test_sudden_jump_loses_tracks_and_restarts() -> None:
    frames = _synthetic_sequence()
    other = textured_image(seed=99)
    fe = VisualFrontend(CAM, "cam0", Map())
    fe.process(frames[0], 1)
    r = fe.process(other, 2)
    assert r.status == "tracking_lost" and r.counts["tracked"] < 0.1 * 200
    assert r.is_keyframe and r.keyframe_reason == "few_tracks" and len(r.new_ids) > 100
    assert fe.map.removal_counts["lost"] + fe.map.removal_counts["outlier"] > 100


def test_tag_quads_are_masked_for_new_corners() -> None:
    img = textured_image(seed=12)
    quad = np.array([[200.0, 400.0], [500.0, 400.0], [500.0, 100.0], [200.0, 100.0]])
    fe = VisualFrontend(CAM, "cam0", Map(), VisualConfig())
    r = fe.process(img, 1, tags=[quad])
    inside = (r.uv[:, 0] > 195) & (r.uv[:, 0] < 505) & (r.uv[:, 1] > 95) & (r.uv[:, 1] < 405)
    assert len(r) > 50 and not inside.any()


def test_result_is_immutable_and_input_checked(tmp_path: Path) -> None:
    fe = VisualFrontend(CAM, "cam0", Map())
    r = fe.process(textured_image(seed=13), 100)
    with pytest.raises(ValueError, match="read-only"):
        r.uv[0, 0] = 1.0
    with pytest.raises(TypeError):
        r.counts["new"] = 3  # type: ignore[index]
    assert r.observations()[0].point_id == int(r.point_ids[0])
    np.testing.assert_allclose(r.xn, CAM.undistort(r.uv))
    with pytest.raises(DatasetError, match="is 100x50 but the calibration says 752x480"):
        fe.process(np.zeros((50, 100), np.uint8), 200)
    late = fe.process(textured_image(seed=13), 100)  # same t_ns again: skipped, not raised
    assert late.status == "out_of_order_frame" and len(late) == 0
    with pytest.raises(DatasetError, match="grayscale uint8"):
        fe.process(np.zeros((480, 752), np.float32), 300)


def test_pure_rotation_gives_no_parallax_keyframe_when_poses_are_known() -> None:
    from tagvio.geometry.lie import so3_exp

    base = textured_image(seed=21)
    K = CAM.K

    def run(with_poses: bool) -> list[str]:
        fe = VisualFrontend(CAM, "cam0", Map())
        reasons = []
        for k in range(7):
            R_w_c = so3_exp(np.array([0.0, np.radians(1.0) * k, 0.0]))  # yaw, 1 degree per frame
            H = K @ R_w_c.T @ np.linalg.inv(K)  # exact image motion of a pure rotation
            img = cv2.warpPerspective(
                base, H, (752, 480), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
            )
            T = np.eye(4)
            T[:3, :3] = R_w_c
            r = fe.process(img, (k + 1) * 50 * MS, T if with_poses else None)
            reasons.append(r.keyframe_reason)
        return reasons

    assert "parallax" in run(with_poses=False)  # 6 degrees move the tracks by ~48 px
    assert "parallax" not in run(with_poses=True)  # but none of it is translation


def test_reusing_each_reduced_image_changes_no_track(monkeypatch: pytest.MonkeyPatch) -> None:
    """The KLT reuses the previous frame's reduced image (also across a skipped frame): the same
    ids, pixels and coordinates as reducing both images at every frame."""
    import tagvio.frontend.visual as visual

    frames = _synthetic_sequence()
    seq = [frames[0], frames[1], np.zeros_like(frames[0]), frames[2], frames[3], frames[4], frames[5]]

    def run() -> list[FrontendResult]:
        fe = VisualFrontend(CAM, "cam0", Map())
        return [fe.process(img, (k + 1) * 50 * MS) for k, img in enumerate(seq)]

    reused = run()
    fresh_klt = visual.track_klt
    monkeypatch.setattr(visual, "track_klt", lambda *a, prev_tracked=None, **kw: fresh_klt(*a, **kw))
    fresh = run()
    assert [r.status for r in reused][:3] == ["first_frame", "ok", "black_frame"]
    for r, f in zip(reused, fresh, strict=True):
        np.testing.assert_array_equal(r.point_ids, f.point_ids)
        np.testing.assert_array_equal(r.uv, f.uv)
        np.testing.assert_array_equal(r.xn, f.xn)
