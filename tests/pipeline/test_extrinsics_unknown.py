"""``estimator.extrinsics_unknown`` in a run configuration: checked against the run's cameras
with one-line errors, and listed in summary.json's estimated extrinsics."""

from __future__ import annotations

from pathlib import Path

import pytest

from tagvio.errors import ConfigError
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.setup import prepare_run

from . import synthetic


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("data") / "ds", duration_s=0.2)


def test_extrinsics_unknown_reaches_the_estimator_config(dataset: Path) -> None:
    setup = prepare_run(dataset, RunConfig.from_dict({"estimator": {"extrinsics_unknown": ["cam1"]}}))
    assert setup.estimator.extrinsics_unknown == ("cam1",)


def test_extrinsics_unknown_errors_name_the_key_and_the_fix(dataset: Path) -> None:
    with pytest.raises(ConfigError, match=r"estimator.extrinsics_unknown names camera 'cam1', which this run "
                                          r"does not use \(cameras: cam0\)"):
        prepare_run(dataset, RunConfig.from_dict({"cameras": ["cam0"],
                                                  "estimator": {"extrinsics_unknown": ["cam1"]}}))
    with pytest.raises(ConfigError, match=r"estimator.extrinsics_unknown lists every camera of the run "
                                          r"\(cam0, cam1\): at least one needs a known pose"):
        prepare_run(dataset, RunConfig.from_dict({"estimator": {"extrinsics_unknown": ["cam0", "cam1"]}}))
    with pytest.raises(ConfigError, match=r"estimator.extrinsics_unknown must be a list of camera names"):
        RunConfig.from_dict({"estimator": {"extrinsics_unknown": 3}})


def test_a_camera_never_found_is_named_in_the_summary(dataset: Path, tmp_path: Path) -> None:
    """0.2 s (5 frames) are too few for cam1's pose (5 agreeing samples after the start): the
    summary says so and does not list cam1 as estimated."""
    import json

    from tagvio.pipeline.runner import run

    cfg = RunConfig.from_dict({"estimator": {"extrinsics_unknown": ["cam1"], "use_imu": False}})
    res = run(dataset, tmp_path / "out", cfg)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert res.status == "complete"
    assert s["static_parameters"]["extrinsics_uninitialized"] == ["cam1"]
    assert s["static_parameters"]["extrinsics_estimated"] == []
    assert s["states"] == 5 and s["estimator_counts"]["detections_held_extrinsics_unknown"] > 0
    assert any(n.startswith("estimator.extrinsics_unknown: the pose of cam1 was never found")
               for n in s["notes"])
