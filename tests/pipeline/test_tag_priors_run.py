"""``tagvio run`` with a tag map of priors: the estimated poses of the map's prior tags reach
``tags_estimated.yaml`` and ``summary.json`` (the fixed tags stay as given)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import TagMap, read_tag_map, write_tag_map
from tagvio.pipeline.config import RunConfig
from tagvio.pipeline.runner import run
from tagvio.sim.scenario import load_scenario
from tagvio.sim.writer import simulate

MOVED = {("tag36h11", 100), ("tag36h11", 101)}


def test_run_writes_the_estimated_poses_of_prior_tags(tmp_path: Path) -> None:
    data = simulate(load_scenario("default"), tmp_path / "ds", seed=2, duration_s=4.0, render=False)
    truth = read_tag_map(data / "tags.yaml")
    off = se3_exp(np.array([0.0, 0.02, 0.0, 0.03, -0.02, 0.01]))
    given = TagMap(tuple(replace(t, T_m_t=t.T_m_t @ off, position_sigma_m=(0.1,) * 3,
                                 rotation_sigma_rad=(0.1,) * 3) if t.key in MOVED else t
                         for t in truth.tags))
    write_tag_map(tmp_path / "given.yaml", given)
    res = run(data, tmp_path / "out", RunConfig().with_overrides(tag_map=tmp_path / "given.yaml"))
    assert res.status == "complete"
    est = read_tag_map(tmp_path / "out" / "tags_estimated.yaml")
    for t in truth.tags:
        e = est.get(*t.key)
        assert e is not None
        if t.key in MOVED:  # moved back from 38 mm off to the truth
            assert np.linalg.norm(e.T_m_t[:3, 3] - t.T_m_t[:3, 3]) < 3e-3
        else:
            np.testing.assert_allclose(e.T_m_t, t.T_m_t, atol=1e-9)
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    flagged = {(d["family"], d["id"]) for d in s["static_parameters"]["tags"] if d["estimated"]}
    assert flagged == MOVED
