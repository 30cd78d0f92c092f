"""The full batch as the maximum likelihood fit on a real recording (shared data; skipped where
absent): on TagSLAM's test_23 it reprojects no worse than TagSLAM's own solution on the same
detections (issue 17's acceptance), computed as ``benchmarks/tagslam_suite.py`` does."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from _tagslam_cases import import_case, tagslam_suite
from tagvio.pipeline.config import load_run_config


def test_test_23_batch_reprojects_no_worse_than_tagslam(tagslam_case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """``source.tag_pixel_offset: 0``: TagSLAM fitted the corners of its messages as they are
    (no half-pixel shift), so only with the same corners are the two fits of the same data and
    the least-squares batch must reach at most TagSLAM's RMS (measured: 0.58876885 vs 0.58876891
    px; with the robust corner factors alone, as before the second stage, 0.5926 px).
    With the detector's default offset (-0.5 px for this UMich detector) the fit is of other
    corners, and the suite compares those against TagSLAM's."""
    from tagvio.pipeline.runner import run

    case = tagslam_case(23)
    result, run_yaml = import_case(case, tmp_path / "import")
    cfg = load_run_config(run_yaml)
    cfg = dataclasses.replace(cfg, source=dataclasses.replace(cfg.source, tag_pixel_offset=0.0))
    out = tmp_path / "run"
    res = run(case / "tag_detections.bag", out, cfg.with_overrides(full_batch=True))
    s = res.summary
    assert s["status"] == "complete" and s["batch"]["converged"] is True
    assert s["estimator_counts"]["batch_detections_rejected"] == 0  # no gross outlier in this case
    suite = tagslam_suite()
    rep = suite.reprojection(case, cfg, result, out, suite._reference(case, result.trajectory_body))
    assert rep["corners"] > 7000
    assert rep["tagvio_px"] <= rep["tagslam_px"] + 1e-6, rep
    # the batch's own RMS (its fitted corners) is the suite's on the corners both solutions have
    assert abs(s["reprojection_rms_px"] - rep["tagvio_px"]) < 1e-3


def test_test_8_every_frame_gets_a_state_and_the_batch_fits_as_tagslam(tagslam_case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """test_8 (4 cameras, 3 without a pose; the map tag leaves camera 0's view after 19 of 158
    frames, the other tags are never seen with it early): the frames that see only pending tags
    create them from their earlier sightings (both IPPE poses, chosen jointly), the far tags'
    camera samples agree within their own depth error, so every frame gets a state (before: 16 of
    158), and the full batch with the views the MHE held back (cameras found later) reprojects
    the messages' corners no worse than TagSLAM's solution (measured 0.7895 vs 0.7896 px)."""
    from tagvio.pipeline.runner import run

    case = tagslam_case(8)
    result, run_yaml = import_case(case, tmp_path / "import")
    cfg = load_run_config(run_yaml)
    assert cfg.source.tag_pixel_offset == 0.0  # the import fits the corners as TagSLAM does
    out = tmp_path / "run"
    s = run(case / "tag_detections.bag", out, cfg.with_overrides(full_batch=True)).summary
    assert s["status"] == "complete" and s["batch"]["converged"] is True
    assert s["states"] >= 0.95 * 158
    counts = s["estimator_counts"]
    assert counts["extrinsics_initialized"] == 3 and counts["batch_detections_added"] > 300
    suite = tagslam_suite()
    rep = suite.reprojection(case, cfg, result, out, suite._reference(case, result.trajectory_body))
    assert rep["corners"] > 8000
    assert rep["tagvio_px"] <= rep["tagslam_px"] + 1e-4, rep


def test_test_7_imported_batch_fits_every_corner_below_tagslam(tagslam_case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """test_7 (4 fisheye cameras, noisy: TagSLAM's own solution reprojects at 3.14 px RMS): the
    import writes ``estimator.batch_outlier_px: null``, as TagSLAM fits every corner by least
    squares, so the full batch leaves out no detection and reprojects all of them below TagSLAM's
    solution (measured 2.31 vs 3.14 px; with tagvio's default of 10 px it left out the gross
    detections and the RMS over all corners was 3.52 px, median 0.27 px)."""
    from tagvio.pipeline.runner import run

    case = tagslam_case(7)
    result, run_yaml = import_case(case, tmp_path / "import")
    cfg = load_run_config(run_yaml)
    assert cfg.estimator.batch_outlier_px is None
    out = tmp_path / "run"
    s = run(case / "tag_detections.bag", out, cfg.with_overrides(full_batch=True)).summary
    assert s["status"] == "complete" and s["batch"]["converged"] is True
    assert s["estimator_counts"]["batch_detections_rejected"] == 0
    suite = tagslam_suite()
    rep = suite.reprojection(case, cfg, result, out, suite._reference(case, result.trajectory_body))
    assert rep["corners"] > 12000
    assert rep["tagvio_px"] < 0.8 * rep["tagslam_px"], rep


def test_test_21_odometry_at_the_first_camera_s_stamp_fits_as_tagslam(tagslam_case, tmp_path: Path) -> None:  # type: ignore[no-untyped-def]
    """test_21 (four cameras in approximate sync, Basalt's odometry at 30 Hz, TagSLAM's adaptive
    noise): TagSLAM's frame, and with it the odometry's relative pose, is at its first camera's
    stamp; the import writes ``source.frame_time_camera`` so, and the full batch then reaches
    TagSLAM's fit: measured 0.3797721 vs 0.3797720 px (3e-7 relative, the solvers' stopping
    tolerance). With the earliest stamp of each set (up to 15 ms before, tagvio's default) the
    odometry was taken at other times and the RMS was 0.379793 px (5.5e-5 relative)."""
    from tagvio.pipeline.runner import run

    case = tagslam_case(21)
    result, run_yaml = import_case(case, tmp_path / "import")
    cfg = load_run_config(run_yaml)
    assert cfg.source.frame_time_camera == "cam0" and cfg.estimator.odometry_noise == "adaptive"
    out = tmp_path / "run"
    s = run(case / "tag_detections.bag", out, cfg.with_overrides(full_batch=True)).summary
    assert s["status"] == "complete" and s["batch"]["converged"] is True
    assert s["estimator_counts"]["odometry_factors"] > 400
    suite = tagslam_suite()
    rep = suite.reprojection(case, cfg, result, out, suite._reference(case, result.trajectory_body))
    assert rep["corners"] == 12284
    assert rep["tagvio_px"] <= rep["tagslam_px"] * (1 + 1e-6), rep
