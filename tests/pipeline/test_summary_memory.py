"""summary.json's statistics (ATE, NEES, stage timings) from the files the run writes, and a
builder whose memory does not grow with the number of frames (issue #18 item 4).

``summary_stats_golden.json`` holds the statistics the in-memory implementation (every pose and
timing kept in lists) gave on the run of :func:`_run`; the statistics computed from the run's files
must be the same numbers."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tagvio.estimator.types import FrameMeasurements, State, StepResult
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run
from tagvio.pipeline.summary import SummaryBuilder
from tagvio.pipeline.summary_stats import RunningStats, stats_of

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
    """Equal, float by float (the TUM and CSV text keep every double exactly), naming the first
    difference."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: {a} != {b}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert a == b or (math.isnan(a) and math.isnan(b)), f"{path}: {a!r} != {b!r}"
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


def _footprint(obj: Any, seen: set[int] | None = None) -> int:
    """Bytes held by ``obj`` and everything it refers to (containers, arrays, attributes)."""
    seen = set() if seen is None else seen
    if id(obj) in seen or isinstance(obj, type):
        return 0
    seen.add(id(obj))
    size = sys.getsizeof(obj)
    if isinstance(obj, np.ndarray):
        return size + (obj.nbytes if obj.base is not None else 0)
    if isinstance(obj, dict):
        return size + sum(_footprint(k, seen) + _footprint(v, seen) for k, v in obj.items())
    if isinstance(obj, list | tuple | set | frozenset):
        return size + sum(_footprint(v, seen) for v in obj)
    for name in getattr(type(obj), "__slots__", ()):
        size += _footprint(getattr(obj, name, None), seen)
    if hasattr(obj, "__dict__"):
        size += _footprint(vars(obj), seen)
    return size


def _feed(builder: SummaryBuilder, n: int) -> None:
    """``n`` frames as the run loop gives them: a step, an online state with a covariance, the
    smoothed states leaving the window."""
    statuses = ("ok", "initializing", "skipped: no usable measurement")
    for k in range(n):
        t = 1_000_000_000_000 + 50_000_000 * k
        s = State(t, synthetic.pose(t), np.zeros(3), np.zeros(3), np.zeros(3))
        timing = {"build": 0.1 + 1e-3 * (k % 17), "optimize": 0.5 + 1e-3 * (k % 13), "total": 0.7 + 1e-3 * k}
        if k % 3:
            timing["marginalize"] = 0.01 * (k % 5)
        builder.step(FrameMeasurements(t), StepResult(s, [s], timing, statuses[k % 3], {}), 0.2 + 1e-3 * k)
        builder.add_online(s, np.eye(6) * 1e-4)
        builder.add_smoothed([s])


def test_the_in_memory_implementation_grew(tmp_path: Path) -> None:
    """The footprint measure sees a list that grows per frame (as the builder's used to)."""
    class Growing:
        def __init__(self) -> None:
            self.online: list[tuple[int, Any]] = []

    sizes = []
    for n in (1000, 4000):
        g = Growing()
        g.online.extend((k, np.eye(4)) for k in range(n))
        sizes.append(_footprint(g))
    assert sizes[1] > 3.5 * sizes[0]


def test_the_builder_does_not_grow_with_the_number_of_frames(tmp_path: Path) -> None:
    sizes = []
    for n in (1000, 4000):  # counts beyond 256, the ints Python shares
        builder = SummaryBuilder(None, tmp_path)  # type: ignore[arg-type]  # collecting needs no setup
        _feed(builder, n)
        sizes.append(_footprint({k: v for k, v in vars(builder).items() if k != "setup"}))
        assert builder.frames == builder.n_online == builder.n_online_cov == builder.n_smoothed == n
    assert sizes[1] == sizes[0]


def test_running_statistics_are_those_of_every_value() -> None:
    rng = np.random.default_rng(3)
    values = rng.exponential(2.0, size=1000)
    acc = RunningStats()
    for v in values:
        acc.add(float(v))
    full, running = stats_of(values), acc.to_dict()
    assert full is not None and running is not None
    assert running["median"] is None and running["p95"] is None and running["n"] == full["n"] == 1000
    assert running["max"] == full["max"]
    assert running["mean"] == pytest.approx(full["mean"], rel=1e-12)
    assert RunningStats().to_dict() is None and stats_of([]) is None


def test_running_summaries_hold_the_running_statistics(dataset: Path, tmp_path: Path) -> None:
    """The summary.json rewritten during the run (every output.static_every_frames frames) holds
    count, mean and max of each stage; median and p95 are null until the end."""
    seen: list[dict[str, Any]] = []

    def peek(k: int) -> None:
        if k == 12:  # after the rewrite at frame 10
            seen.append(json.loads((tmp_path / "out" / "summary.json").read_text(encoding="utf-8")))

    cfg = RunConfig.from_dict({"output": {"static_every_frames": 5}})

    def make(rig: Any, tag_map: Any, config: Any) -> FakeEstimator:
        return _VaryingTiming(rig, tag_map, config, on_frame=peek)

    final = run(dataset, tmp_path / "out", cfg, estimator_factory=make).summary
    (running,) = seen
    assert running["status"] == "running" and running["frames"] == 10
    build = [0.125 * (k % 5 + 1) for k in range(1, 11)]  # _VaryingTiming's first 10 frames
    expected = {"median": None, "p95": None, "mean": pytest.approx(np.mean(build)), "max": max(build),
                "n": 10}
    assert running["timing_ms"]["build"] == expected
    assert running["timing_ms"]["marginalize"]["n"] == 7  # not in frames 3, 6, 9
    assert final["timing_ms"]["build"]["median"] == 0.375 and final["timing_ms"]["build"]["n"] == 21
