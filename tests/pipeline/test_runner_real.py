"""The run on the real recordings in ../shared/data (skipped where absent)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from tagvio.io.tagmap import read_tag_map
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run


def test_cam_april_tags_stereo_detections_without_imu(cam_april_tags: Path, tmp_path: Path) -> None:
    res = run(cam_april_tags, tmp_path / "out")
    s = res.summary
    assert s["status"] == "complete" and s["imu"] is False
    assert s["tag_detections"] == {"cam0": "file", "cam1": "file"}
    # 30 stereo pairs with equal stamps: 30 frames; a state for (nearly) each (the map fixes the gauge)
    assert s["frames"] == 30 and s["states"] >= 25
    assert 0.0 < s["reprojection_rms_px"] < 1.5
    est = read_tag_map(tmp_path / "out" / "tags_estimated.yaml")
    assert len(est) == len(read_tag_map(cam_april_tags / "tags.yaml")) == 36
    assert s["ate"] is None  # no ground truth in this recording


def test_cam_april_tags_has_no_images_for_visual_odometry(cam_april_tags: Path, tmp_path: Path) -> None:
    import re

    import pytest

    from tagvio.errors import DatasetError

    msg = (f"{cam_april_tags}: mode 'vo' tracks features in every camera's images, but cameras 'cam0', "
           "'cam1' have only recorded tag detections, no images; use --mode tags")
    with pytest.raises(DatasetError, match=re.escape(msg) + "$"):
        run(cam_april_tags, tmp_path / "out", RunConfig.from_dict({"mode": "vo"}))
    assert not (tmp_path / "out").exists()


def test_euroc_micro_images_without_tags_is_reported_not_a_crash(euroc_micro: Path, tmp_path: Path) -> None:
    cfg = RunConfig.from_dict(
        {"cameras": ["cam1"], "frontend": {"quad_decimate": 2.0}, "estimator": {"tag_size_m": 0.1}}
    )
    res = run(euroc_micro, tmp_path / "out", cfg)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    # V1_01 has no AprilTags: the estimator never starts, and the run says so (status failed)
    assert s == res.summary and s["status"] == "failed" and s["error"] is None
    assert s["reason"].startswith("no state estimated: in 95 frames; the estimator's last status: "
                                  "initializing")
    assert s["tag_detections"] == {"cam1": "images"}
    # cam1/data.csv lists 99 images of which 95 exist: the missing ones are reported and skipped
    assert s["frames"] == 95
    assert any("4 of 99 listed images are missing" in n for n in s["notes"])
    assert s["states"] == 0
    assert any("produced no state in 95 frames; its last status: initializing" in n for n in s["notes"])


def test_euroc_micro_vo_at_rest_holds_still(euroc_micro: Path, tmp_path: Path) -> None:
    """The real MAV standing on the floor with its rotors on (4.7 s; 0.5-1.5 m/s^2 of accelerometer
    vibration): ``--mode vo`` starts without tags (no tag map needed). With one camera the scene
    gives no parallax, so the zero-velocity updates hold the pose and without them the IMU alone
    drifts; with the stereo pair the points triangulated from both views hold it even without."""
    moved = {}
    for zupt, cams in ((True, ["cam0"]), (False, ["cam0"]), (False, ["cam0", "cam1"])):
        cfg = RunConfig.from_dict({"mode": "vo", "cameras": cams,
                                   "estimator": {"zero_velocity_updates": zupt},
                                   "evaluation": {"align": "none"}})
        out = tmp_path / f"zupt_{zupt}_{len(cams)}"
        res = run(euroc_micro, out, cfg)
        assert res.summary["status"] == "complete" and res.summary["states"] >= 85
        assert res.summary["estimator_counts"].get("zero_velocity_updates", 0) >= (60 if zupt else 0)
        tum = np.loadtxt(out / "trajectory.tum")
        moved[(zupt, len(cams))] = float(np.max(np.linalg.norm(tum[:, 1:4] - tum[0, 1:4], axis=1)))
    print({k: f"{1e3 * v:.1f} mm" for k, v in moved.items()})
    assert moved[(True, 1)] < 0.02  # m
    assert moved[(False, 1)] > 0.1  # the IMU alone drifts
    assert moved[(False, 2)] < 0.02  # measured 3.1 mm: stereo points hold it
