"""Without an IMU the first seconds fit the detections as well as the rest (issue 17, item 5), on
TagSLAM's shared single-camera cases (real MIT and UMich detections; skipped where absent).

The check is the fit: per-frame corner reprojection RMS of the full batch's poses and tags
(:func:`tagvio.evaluation.reprojection.frame_reprojection`), the first 3 s pooled against the run's
median frame, and the whole run against TagSLAM's own solution on the same detections.

Test 16 (one known 0.16 m tag 3 m away, four unknown ones beside it in every frame) failed before:
the constant-velocity prediction placed each sighting of an unknown tag through a pose a few pixels
off, so the sightings disagreed and three of the four tags were never added; and the sightings before
a tag's creation were dropped, so the first seconds were fitted to the small known tag alone
(first 3 s 0.45 px against a median frame of 0.30 px, 0.43 px against 0.08 px once the tags were
added; the moving horizon estimator's first second 0.43 px until its window kept those states).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.evaluation.reprojection import FrameReprojection, frame_reprojection
from tagvio.geometry.lie import se3_from_pos_quat_xyzw
from tagvio.io.records import TagDetectionsMessage
from tagvio.io.tagmap import read_tag_map
from tagvio.io.trajectory import read_trajectory

START_S = 3.0


def _fit(case: Path, out: Path, result: Any, imported: Path) -> FrameReprojection:
    """The run's corners per frame: T_w_b from states.csv (with static cameras, trajectory.tum is
    the moving body's pose in the map), tags of the imported map and of the run."""
    from tagvio.io.bag import BagTopics
    from tagvio.io.bag_reader import BagSource

    cal, topic = result.cameras[0], result.tag_topics["cam0"]
    src = BagSource(case / "tag_detections.bag", topics=BagTopics(tags={"cam0": topic}))
    msgs = [TagDetectionsMessage(r.t_ns, r.camera, tuple(type(d)("tag36h11", d.tag_id, d.corners)
                                                         for d in r.detections))
            for r in src.stream(images=False, imu=False) if isinstance(r, TagDetectionsMessage)]
    tr = read_trajectory(out / "states.csv", fmt="euroc")
    T_w_b = {int(t): se3_from_pos_quat_xyzw(p, q) for t, p, q in zip(tr.t_ns, tr.p, tr.q_xyzw)}
    tags = {s.key: (s.T_m_t, s.size) for f in (imported / "tags.yaml", out / "tags_estimated.yaml")
            for s in read_tag_map(f).tags}
    return frame_reprojection(T_w_b, {"cam0": cal}, tags, msgs, max_dt_ns=1_000)


@pytest.mark.parametrize(("n", "tagslam_rms_px", "full_batch", "vs_tagslam"),
                         [(16, 0.097, True, 1.05), (23, 0.923, True, 1.05), (16, 0.097, False, 1.5)])
def test_first_seconds_fit_as_well_as_the_rest(tagslam_case: Callable[[int], Path], tmp_path: Path,
                                               n: int, tagslam_rms_px: float, full_batch: bool,
                                               vs_tagslam: float) -> None:
    """The full batch, and the moving horizon estimator's smoothed states (whose window keeps the
    states that saw a tag not created yet: settling.py)."""
    from _tagslam_cases import import_case
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.runner import run

    case = tagslam_case(n)
    result, run_yaml = import_case(case, tmp_path / "files")
    cfg = load_run_config(run_yaml).with_overrides(full_batch=full_batch)
    s = run(case / "tag_detections.bag", tmp_path / "out", cfg).summary
    assert s["status"] == "complete" and s["states"] == s["frames"]
    r = _fit(case, tmp_path / "out", result, tmp_path / "files")
    assert not r.skipped  # every tag seen is in the map or estimated
    first = (r.t_ns - r.t_ns[0]) * 1e-9 < START_S
    pooled = float(np.sqrt(np.sum(r.rms_px[first] ** 2 * r.n_corners[first]) / np.sum(r.n_corners[first])))
    assert pooled <= 1.5 * r.median_px, (pooled, r.median_px)
    # a maximum likelihood fit on the same detections: no worse than TagSLAM's solution (its /tf;
    # test 23's UMich corners are read half a pixel shifted, which TagSLAM does not do)
    assert r.overall_rms_px <= vs_tagslam * tagslam_rms_px
    if n == 16 and full_batch:
        # TagSLAM's rig has no motion model here: the import keeps tagvio's random walk at a
        # negligible weight, so the batch is TagSLAM's least-squares problem and reaches its fit
        # (measured 0.0974021067138 px for both, on the suite's corners; with tagvio's default
        # walk of 1 m and 1 rad per sqrt(s) it was 0.097442 px, 0.04 % above)
        from _tagslam_cases import tagslam_suite
        from tagvio.interop.tagslam import NO_MOTION_MODEL_SIGMA

        assert cfg.estimator.motion_sigma_pos == cfg.estimator.motion_sigma_rot == NO_MOTION_MODEL_SIGMA
        suite = tagslam_suite()
        rep = suite.reprojection(case, cfg, result, tmp_path / "out",
                                 suite._reference(case, result.trajectory_body))
        assert rep["corners"] == 5884
        assert rep["tagvio_px"] <= rep["tagslam_px"] + 1e-9, rep


def test_a_camera_that_leaves_the_map_is_tracked_by_the_tags_it_mapped(
        tagslam_case: Callable[[int], Path], tmp_path: Path) -> None:
    """TagSLAM's test 13 (a hand-held 2048x2048 camera at 2.3 Hz through an aviary of tag boards,
    one board of known pose): after 90 s the camera sees only tags it estimated itself. Their
    current estimates must give the new state's pose (before, only the map's tags did: from there on
    every frame was skipped, 'no usable measurement', and the run diverged when it came back)."""
    from _tagslam_cases import import_case
    from tagvio.estimator.mhe import MovingHorizonEstimator
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.frames import FrameAssembler
    from tagvio.pipeline.measure import FrameFrontend, MeasuredFrame, measurement_stream
    from tagvio.pipeline.setup import prepare_run

    case = tagslam_case(13)
    cfg = load_run_config(import_case(case, tmp_path / "files")[1])
    setup = prepare_run(case / "tag_detections.bag", cfg)
    est = MovingHorizonEstimator(setup.rig, setup.tag_map, setup.estimator)
    assembler = FrameAssembler(setup.cameras, ["cam0"], wait_for_imu=False)
    frames = (i for i in measurement_stream(setup, assembler, FrameFrontend(setup))
              if isinstance(i, MeasuredFrame))
    try:
        statuses = [est.add_frame(next(frames).measurements).status for _ in range(215)]
    finally:
        frames.close()
    assert statuses.count("ok") >= 213, sorted(set(statuses))
    # boards of unknown pose (estimator.tag_boards): a first sighting brings the board's 6 tags
    assert len(est.statics.variable_tags) >= 30 and est.counts["tags_added"] >= 5
    assert est.counts["divergences"] == 0


def _synthetic_start() -> tuple[object, object, list[object], dict[int, np.ndarray], np.ndarray, np.ndarray]:
    """A camera 3 m in front of a small known tag and a large unknown one, moving sideways with a
    slow turn (no IMU), exact corners plus 0.1 px noise: (rig, tag map, frames, poses, T_w_known,
    T_w_unknown)."""
    from tagvio.estimator.types import FrameMeasurements
    from tagvio.geometry.camera import PinholeCamera
    from tagvio.geometry.lie import se3_exp
    from tagvio.io.calibration import CameraCalibration, SensorRig
    from tagvio.io.records import TagDetection
    from tagvio.io.tagmap import TagMap, TagSpec, tag_corners

    cam = CameraCalibration("cam0", PinholeCamera(1280, 1024, 1500.0, 1500.0, 640.0, 512.0), np.eye(4))
    T_known, T_unknown = np.eye(4), np.eye(4)
    T_unknown[:3, 3] = [0.6, 0.0, 0.0]
    rng = np.random.default_rng(7)
    frames, poses = [], {}
    for k in range(80):
        t = 1_000_000_000 + k * 100_000_000
        T_w_c = se3_exp(np.array([np.pi, 0.0, 0.0, 0.0, 0.0, 0.0]))  # looking along -z at the tags
        T_w_c[:3, 3] = [-0.4 + 0.01 * k, 0.05 * np.sin(0.2 * k), 3.0]
        T_w_c = T_w_c @ se3_exp(np.array([0.0, 0.004 * k, 0.0, 0.0, 0.0, 0.0]))
        poses[t] = T_w_c
        dets = []
        for tid, T, size in ((0, T_known, 0.16), (1, T_unknown, 0.3)):
            p_w = tag_corners(size) @ T[:3, :3].T + T[:3, 3]
            T_c_w = np.linalg.inv(T_w_c)
            uv, _ = cam.camera.project(p_w @ T_c_w[:3, :3].T + T_c_w[:3, 3])
            dets.append(TagDetection("tag36h11", tid, uv + rng.normal(0.0, 0.1, uv.shape)))
        frames.append(FrameMeasurements(t, {"cam0": TagDetectionsMessage(t, "cam0", tuple(dets))}))
    rig = SensorRig(imu=None, cameras=(cam,))
    return rig, TagMap((TagSpec("tag36h11", 0, 0.16, T_known),)), frames, poses, T_known, T_unknown


def test_sightings_before_a_tags_creation_constrain_their_states() -> None:
    """Synthetic (no shared data): the unknown tag is created once its sightings rule out its
    other IPPE pose (3 sightings here, before they span 5 deg of parallax); its earlier sightings
    then become factors on their states (MHE window and full batch), so the
    first states are as accurate as the later ones, not fitted to the small known tag alone."""
    from tagvio.estimator.batch import run_full_batch
    from tagvio.estimator.config import EstimatorConfig

    rig, tag_map, frames, poses, _, T_unknown = _synthetic_start()
    cfg = EstimatorConfig(tag_size_m=0.3, use_imu=False)
    res = run_full_batch(rig, tag_map, None, frames, cfg)  # type: ignore[arg-type]
    assert res.counts["tags_added"] == 1 and res.counts["tag_sightings_pending_init"] == 2
    assert res.counts["tag_sightings_late"] == res.counts["tag_sightings_pending_init"]
    assert res.counts.get("tag_sightings_late_dropped", 0) == 0
    err = np.array([np.linalg.norm(s.T_w_b[:3, 3] - poses[s.t_ns][:3, 3]) for s in res.states])
    early = err[: res.counts["tag_sightings_pending_init"]]
    assert early.max() < 2.5 * np.median(err), (early.max(), np.median(err))  # before: 3.9x
    T_est = res.static.tags[("tag36h11", 1)]
    assert np.linalg.norm(T_est[:3, 3] - T_unknown[:3, 3]) < 0.01
