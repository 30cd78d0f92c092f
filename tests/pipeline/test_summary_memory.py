"""summary.json's statistics (ATE, NEES, stage timings) from the files the run writes, and a
builder whose memory does not grow with the number of frames (issue #18 item 4).

``summary_stats_golden.json`` holds the statistics the in-memory implementation (every pose and
timing kept in lists) gave on the run of :func:`_run`; the statistics computed from the run's files
must be the same numbers."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.estimator.types import FrameMeasurements, StepResult
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run

from . import synthetic
from .fakes import FakeEstimator

GOLDEN = Path(__file__).with_name("summary_stats_golden.json")
STATS_KEYS = ("ate", "ate_online", "nees_online")
# The estimator's stages (the fake's, deterministic); frontend and total hold the pipeline's clock.
ESTIMATOR_STAGES = ("build", "optimize", "marginalize", "estimator")


class _VaryingTiming(FakeEstimator):
    """The fake estimator with stage times that vary per frame (multiples of 1/8 ms: exact in
    timing.csv's 3 decimals) and no ``marginalize`` stage in every third frame."""

    def add_frame(self, frame: FrameMeasurements) -> StepResult:
        res = super().add_frame(frame)
        k = len(self.frames)
        timing = {"build": 0.125 * (k % 5 + 1), "optimize": 0.25 * (k % 7 + 1), "total": 0.5 * (k % 4 + 3)}
        if k % 3:
            timing["marginalize"] = 0.125 * (k % 2 + 1)
        return StepResult(res.state, res.marginalized, timing, res.status, res.counts)


def _run(dataset: Path, out: Path) -> dict[str, Any]:
    rng = np.random.default_rng(11)
    sigma = np.array([0.01, 0.02, 0.01, 0.05, 0.03, 0.04])
    xis = rng.normal(size=(64, 6)) * sigma
    cfg = RunConfig.from_dict({"output": {"covariance": True, "static_every_frames": 5},
                               "estimator": {"batch_size": 4}})

    def make(rig: Any, tag_map: Any, config: Any) -> FakeEstimator:
        return _VaryingTiming(rig, tag_map, config, pose_error=lambda k: xis[k], sigma6=sigma)

    return run(dataset, out, cfg, estimator_factory=make).summary


def _same(a: Any, b: Any, path: str = "") -> None:
    """Equal structure; floats equal to 1e-12 relative (the poses pass through the TUM text, which
    keeps every double exactly, and a quaternion)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: {a} != {b}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15), f"{path}: {a!r} != {b!r}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return synthetic.write_dataset(tmp_path_factory.mktemp("data") / "ds", drop_frames=(3, 4))


def test_statistics_are_those_of_the_in_memory_implementation(dataset: Path, tmp_path: Path) -> None:
    s = json.loads(json.dumps(_run(dataset, tmp_path / "out")))
    golden = json.loads(GOLDEN.read_text(encoding="utf-8"))
    assert s["timing_ms"]["marginalize"]["n"] < s["timing_ms"]["build"]["n"] == s["frames"]
    assert s["ate"]["matched"] == s["states"] and s["nees_online"]["n"] == s["online_states"]
    for key in STATS_KEYS:
        _same(golden[key], s[key], key)
    for stage in ESTIMATOR_STAGES:
        _same(golden["timing_ms"][stage], s["timing_ms"][stage], stage)
    # the pipeline's own times: the statistics of timing.csv's columns (1 us resolution)
    rows = np.loadtxt(tmp_path / "out" / "timing.csv", delimiter=",", usecols=(2, 7), ndmin=2)
    for col, stage in enumerate(("frontend", "total")):
        got = s["timing_ms"][stage]
        assert got["n"] == len(rows) == s["frames"]
        for name, value in (("median", np.median(rows[:, col])), ("p95", np.percentile(rows[:, col], 95)),
                            ("mean", rows[:, col].mean()), ("max", rows[:, col].max())):
            assert abs(got[name] - value) <= 5e-4, (stage, name, got[name], value)
