"""``tagvio run`` on a simulated EuRoC folder whose camera has a k3 term (gtsam's Cal3DS2 has
none): every mode runs and tracks the truth."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run

K3 = [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05, 0.02]


@pytest.fixture(scope="module")
def rendered_k3(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tagvio.sim.scenario import load_scenario
    from tagvio.sim.writer import simulate

    cam = {"name": "cam0", "preset": "euroc_cam0", "rate_hz": 20.0, "distortion_coefficients": K3}
    out = tmp_path_factory.mktemp("sim") / "k3"
    scenario = load_scenario("default", {"cameras": [cam]})
    simulate(scenario, out, duration_s=3.0, seed=3, render=True, detections=False)
    return out


@pytest.mark.parametrize(("mode", "ate_max"), [("tags", 0.002), ("tags+vo", 0.002), ("vo", 0.01)])
def test_every_mode_runs_on_a_k3_camera(rendered_k3: Path, tmp_path: Path, mode: str, ate_max: float) -> None:
    cfg = RunConfig.from_dict({"mode": mode, "frontend": {"threaded": False, "matching": "thread"},
                               "evaluation": {"align": "none"}, "estimator": {"pixel_sigma_px": 0.3}})
    s = run(rendered_k3, tmp_path / "run", cfg).summary
    assert s["status"] == "complete", s.get("reason")
    # measured: 0.65 mm (tags), 0.65 mm (tags+vo), 3.1 mm (vo)
    assert s["ate"]["translation_m"]["rmse"] < ate_max
    if mode != "tags":
        assert s["estimator_counts"]["vo_observations"] > 1000
