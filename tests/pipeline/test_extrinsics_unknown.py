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
