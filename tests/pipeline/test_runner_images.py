"""The run on rendered images: the frontend detects the tags, the real estimator runs on them;
an unreadable image is skipped and counted, not a crash."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "rendered"
    simulate(load_scenario("default"), out, duration_s=1.0, seed=2, render=True, detections=False)
    return out


def test_detects_tags_in_images_and_skips_an_unreadable_one(rendered: Path, tmp_path: Path) -> None:
    rendered = Path(shutil.copytree(rendered, tmp_path / "data"))  # the fixture stays intact
    images = sorted((rendered / "mav0" / "cam0" / "data").iterdir())
    assert len(images) == 21
    images[15].write_bytes(b"not a png")
    res = run(rendered, tmp_path / "out", RunConfig.from_dict({"evaluation": {"align": "none"}}))
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s == res.summary
    assert s["tag_detections"] == {"cam0": "images"} and s["tag_families"] == ["tag25h9", "tag36h11"]
    assert s["skips"]["images_unreadable"] == 1
    assert any(images[15].name in n for n in s["notes"])
    # every frame reaches the estimator; the one with the unreadable image carries no tags (IMU only)
    assert s["frames"] == 21 and s["status"] == "complete"
    assert s["states"] >= 12
    assert s["timing_ms"]["frontend"]["median"] > 0
    # rendered tags detected by AprilTag 3 give corners within a fraction of a pixel
    assert s["reprojection_rms_px"] < 0.5
    assert s["ate"]["translation_m"]["rmse"] < 0.01


def test_detection_in_a_process_or_thread_changes_nothing_but_speed(rendered: Path, tmp_path: Path) -> None:
    """``tags`` mode: reading, decoding and detection in the matching process (the default), in a
    thread, or in sequence give the same files."""
    outs, skips = {}, {}
    for name, fe in (("process", {}), ("thread", {"matching": "thread"}), ("sequence", {"threaded": False})):
        out = tmp_path / name
        res = run(rendered, out, RunConfig.from_dict({"frontend": fe}))
        assert res.summary["status"] == "complete" and res.summary["frames"] == 21
        outs[name], skips[name] = out, res.summary["skips"]
    # the detector's and the assembler's counts reach the summary from the process too
    assert skips["process"] == skips["thread"] == skips["sequence"]
    for f in ("trajectory.tum", "trajectory_online.tum", "states.csv", "calibration.yaml"):
        for other in ("thread", "sequence"):
            assert (outs["process"] / f).read_bytes() == (outs[other] / f).read_bytes(), (f, other)


def test_tags_are_searched_around_the_last_ones_and_in_full_where_configured(rendered: Path,
                                                                            tmp_path: Path) -> None:
    dets = {}
    for k in (10, 1):
        cfg = RunConfig.from_dict({"frontend": {"tag_full_frame_interval": k}})
        res = run(rendered, tmp_path / f"k{k}", cfg)
        dets[k] = res.summary["tag_detector"]
        assert res.summary["config"]["frontend"]["tag_full_frame_interval"] == k
    assert dets[1]["frames"] == dets[1]["full_frames"] == 21
    assert dets[10]["frames"] == 21 and 3 <= dets[10]["full_frames"] < 21  # frame 0, 10, 20 at least
    assert dets[10]["kept"] == dets[1]["kept"]  # the same tags found


def test_the_detector_options_of_the_configuration_reach_the_detector(rendered: Path, tmp_path: Path) -> None:
    """``frontend.tag_detector``: every detection of the rendered tags is smaller than 1e7 px^2, so
    with that ``min_area_px2`` each is rejected as degenerate, and counted."""
    base = run(rendered, tmp_path / "base", RunConfig.from_dict({"frontend": {"threaded": False}}))
    cfg = RunConfig.from_dict({"frontend": {"threaded": False}}).with_settings(
        ["frontend.tag_detector.min_area_px2=1e7"])
    res = run(rendered, tmp_path / "big", cfg)
    assert base.summary["tag_detector"]["kept"] > 0
    assert res.summary["tag_detector"]["kept"] == 0
    assert res.summary["skips"]["detector_rejected_degenerate"] >= base.summary["tag_detector"]["kept"]
    assert res.summary["config"]["frontend"]["tag_detector"]["min_area_px2"] == 1e7
