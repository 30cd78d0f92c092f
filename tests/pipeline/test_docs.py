"""docs/config.md stays the reference: its example is a valid configuration and every key is documented."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import yaml

from tagvio.estimator.config import EstimatorConfig
from tagvio.pipeline.config import RunConfig

DOC = Path(__file__).resolve().parents[2] / "docs" / "config.md"


def test_the_example_is_a_valid_configuration() -> None:
    text = DOC.read_text()
    block = re.search(r"```yaml\n(.*?)```", text, re.S)
    assert block is not None
    cfg = RunConfig.from_dict(yaml.safe_load(block.group(1)), source=str(DOC), base_dir=DOC.parent)
    assert cfg.cameras == ("cam0", "cam1") and cfg.source.topics.imu == "/imu0"


def _documented() -> set[str]:
    return set(re.findall(r"^\| `([a-z0-9_]+)` \|", DOC.read_text(), re.M))


def _run_keys() -> set[str]:
    d = RunConfig().to_dict()
    sections = ("source", "frontend", "estimator", "evaluation", "output")
    return (set(d) - set(sections)) | {k for sec in sections if sec != "estimator" for k in d[sec]}


def _estimator_keys() -> set[str]:
    return {f.name for f in dataclasses.fields(EstimatorConfig)}


def test_every_pipeline_key_is_documented() -> None:
    missing = _run_keys() - _documented()
    assert not missing, f"run configuration keys missing from {DOC}: {sorted(missing)}"


def test_every_estimator_option_is_documented() -> None:
    missing = _estimator_keys() - _documented()
    assert not missing, (
        f"EstimatorConfig options missing from the estimator table of {DOC}: {sorted(missing)}"
    )


def test_no_documented_key_is_stale() -> None:
    stale = _documented() - _run_keys() - _estimator_keys()
    assert not stale, f"{DOC} documents keys that do not exist: {sorted(stale)}"
