"""Shared scenes of the calibration tests: a short simulated AprilGrid recording (stereo, IMU)."""

from __future__ import annotations

import dataclasses
from functools import lru_cache

from tagvio.estimator.types import FrameMeasurements
from tagvio.io.aprilgrid import AprilGrid
from tagvio.io.tagmap import TagMap, tag_map_of_grid
from tagvio.sim import Recording, generate, load_scenario

GRID = AprilGrid(6, 6, 0.088, 0.3)


@lru_cache(maxsize=4)
def sim_recording(duration_s: float, seed: int = 0, rate_hz: float = 20.0) -> Recording:
    sc = load_scenario("calib-aprilgrid")
    sc = dataclasses.replace(sc, cameras=tuple(dataclasses.replace(c, rate_hz=rate_hz) for c in sc.cameras))
    return generate(sc, seed=seed, duration_s=duration_s)


def frames_of(rec: Recording) -> list[FrameMeasurements]:
    by_t: dict[int, dict] = {}
    for cam, msgs in rec.tag_detections.items():
        for m in msgs:
            by_t.setdefault(m.t_ns, {})[cam] = m
    return [FrameMeasurements(t_ns=t, tags=d) for t, d in sorted(by_t.items())]


def grid_map() -> TagMap:
    return tag_map_of_grid(GRID)
