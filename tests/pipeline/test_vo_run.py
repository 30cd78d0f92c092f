"""``tagvio run --mode tags|tags+vo|vo`` on a simulated EuRoC folder with rendered images: the
outputs of the visual odometry modes (map.ply, map and frontend counts, timing columns), the
deterministic mode, the threaded mode and the refusals."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import TagvioError
from tagvio.mapping.ply import read_ply
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run


@pytest.fixture(scope="module")
def rendered(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "rendered"
    simulate(load_scenario("default"), out, duration_s=4.0, seed=3, render=True, detections=False)
    return out


def _cfg(mode: str, threaded: bool = False) -> RunConfig:  # threaded: the matching thread
    return RunConfig.from_dict({"mode": mode, "frontend": {"threaded": threaded, "matching": "thread"},
                                "evaluation": {"align": "none"}, "estimator": {"pixel_sigma_px": 0.3}})


@pytest.fixture(scope="module")
def runs(rendered: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("runs")
    out = {}
    for name, mode, thr in (("tags", "tags", False), ("vo1", "tags+vo", False), ("vo2", "tags+vo", False),
                            ("thr", "tags+vo", True)):
        run(rendered, base / name, _cfg(mode, thr))
        out[name] = base / name
    return out


def test_tags_plus_vo_outputs(runs: dict[str, Path]) -> None:
    d = runs["vo1"]
    s = json.loads((d / "summary.json").read_text())
    assert s["status"] == "complete" and s["mode"] == "tags+vo"
    assert s["map"]["points"] > 50 and s["map"]["by_state"]["tracked"] > 20
    assert set(s["map"]["removed_by_reason"]) == {"lost", "outlier", "left_window", "bounded_size"}
    assert s["visual_frontend"]["frame_status"]["ok"] > 60
    assert s["visual_frontend"]["counts"]["status_first_frame"] == 1
    assert s["estimator_counts"]["vo_observations"] > 1000
    ply = read_ply(d / "map.ply")
    assert len(ply.ids) == s["map"]["points"] - s["map"]["by_state"].get("candidate", 0)
    rows = list(csv.reader((d / "timing.csv").open()))
    head = rows[0]
    assert "matching_ms" in head and "tags_ms" in head
    k = head.index("matching_ms")
    assert np.median([float(r[k]) for r in rows[1:]]) > 0.5
    # with tags in view all the time, the map points keep the accuracy of the tags
    st = json.loads((runs["tags"] / "summary.json").read_text())
    assert "map" not in st or st["map"] is None
    ate_t, ate_v = st["ate"]["translation_m"]["rmse"], s["ate"]["translation_m"]["rmse"]
    assert ate_v < 1.1 * ate_t + 2e-4 and ate_v < 0.004, (ate_v, ate_t)


def test_deterministic_mode_gives_identical_files(runs: dict[str, Path]) -> None:
    for name in ("trajectory.tum", "trajectory_online.tum", "states.csv", "map.ply"):
        assert (runs["vo1"] / name).read_bytes() == (runs["vo2"] / name).read_bytes(), name


def test_threaded_mode_runs_to_the_end(runs: dict[str, Path]) -> None:
    s = json.loads((runs["thr"] / "summary.json").read_text())
    s1 = json.loads((runs["vo1"] / "summary.json").read_text())
    assert s["status"] == "complete" and s["frames"] == s1["frames"]
    assert s["ate"]["translation_m"]["rmse"] < 0.004


def test_vo_mode_starts_on_tags_then_drops_them(rendered: Path, tmp_path: Path) -> None:
    res = run(rendered, tmp_path / "vo", _cfg("vo"))
    s = res.summary
    assert s["status"] == "complete"
    assert s["ate"]["translation_m"]["rmse"] < 0.03
    assert s["estimator_counts"]["vo_observations"] > 1000
    # the tags start it; once the estimator runs, the images are not searched for tags any more
    skipped = s["skips"]["vo_tags_not_searched"]
    assert s["frames"] - 10 <= skipped < s["frames"]
    assert s["tag_detector"]["frames"] == s["frames"] - skipped


def test_full_batch_refuses_vo_modes(rendered: Path, tmp_path: Path) -> None:
    cfg = RunConfig.from_dict({"mode": "tags+vo", "full_batch": True})
    with pytest.raises(TagvioError, match="--full-batch runs tags only; mode 'tags\\+vo'"):
        run(rendered, tmp_path / "fb", cfg)
    assert not (tmp_path / "fb").exists()


@pytest.fixture(scope="module")
def rendered_with_detections(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    out = tmp_path_factory.mktemp("sim") / "with_detections"  # the simulator's default output
    simulate(load_scenario("default"), out, duration_s=3.0, seed=3, render=True, detections=True)
    return out


def test_vo_with_recorded_detections_tracks_the_images_too(
    rendered_with_detections: Path, tmp_path: Path
) -> None:
    """A folder with tag_detections.csv and images: the tags come from the file and the visual
    frontend still runs on every image (it once ran tags only, silently, with map points 0)."""
    s = run(rendered_with_detections, tmp_path / "vo", _cfg("tags+vo")).summary
    st = run(rendered_with_detections, tmp_path / "tags", _cfg("tags")).summary
    assert s["tag_detections"] == {"cam0": "file"} and s["tag_detector"] is None
    assert s["map"]["points"] > 50 and s["estimator_counts"]["vo_observations"] > 1000
    assert s["visual_frontend"]["frame_status"]["ok"] >= s["frames"] - 2
    assert s["skips"]["detections_without_image"] == 0 and s["skips"]["ignored_images"] == 0
    assert s["frames"] == st["frames"]
    ate_v, ate_t = s["ate"]["translation_m"]["rmse"], st["ate"]["translation_m"]["rmse"]
    assert ate_v < 1.1 * ate_t + 2e-4 and ate_v < 0.004, (ate_v, ate_t)


def test_vo_modes_refuse_cameras_without_images(tmp_path: Path) -> None:
    from tagvio.errors import DatasetError
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    data = tmp_path / "detections_only"
    simulate(load_scenario("default"), data, duration_s=1.0, seed=3, render=False, detections=True)
    msg = (f"{data}: mode 'tags\\+vo' tracks features in every camera's images, but camera 'cam0' has "
           "only recorded tag detections, no images; use --mode tags$")
    with pytest.raises(DatasetError, match=msg):
        run(data, tmp_path / "out", _cfg("tags+vo"))
    assert not (tmp_path / "out").exists()


def test_the_visual_frontend_settings_of_the_configuration_reach_every_camera(rendered: Path) -> None:
    from tagvio.mapping.map import Map
    from tagvio.pipeline.setup import prepare_run
    from tagvio.pipeline.vo import VoFrameFrontend

    cfg = _cfg("tags+vo").with_settings(["frontend.visual.features.max_features=90",
                                         "frontend.visual.klt.levels=2",
                                         "frontend.visual.patches.radius_px=5"])
    fe = VoFrameFrontend(prepare_run(rendered, cfg), Map())
    assert fe.visual.frontends
    for frontend in fe.visual.frontends.values():
        assert frontend.config == cfg.frontend.visual
        assert (frontend.config.features.max_features, frontend.config.klt.levels,
                frontend.config.patches.radius_px) == (90, 2, 5)
        assert frontend.config.klt.window_px == 11  # the frontend's own default, not KltConfig's 21
