"""evaluate_trajectories: every metric together, skipped metrics say why, JSON-ready output."""

from __future__ import annotations

import json

import numpy as np
import pytest
from eval_synth import make_pair

from tagvio.errors import EvaluationError
from tagvio.evaluation import EvaluationConfig, evaluate_trajectories
from tagvio.geometry.lie import se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory


def test_all_metrics_and_json() -> None:
    # no time jitter: matching a pose 3 ms away would add motion to the error and inflate the NEES;
    # a frame that differs by yaw and translation, aligned by posyaw (an SE(3) fit of this nearly
    # planar motion would add its own roll/pitch error of several mrad, and inflate the NEES)
    G = se3_from_rt(so3_exp(np.array([0.0, 0.0, 1.2])), np.array([2.0, -1.0, 0.5]))
    est, ref = make_pair(n=400, seed=2, G=G, sigma_p=0.02, sigma_r=0.004, jitter_ms=0.0)
    cov = np.tile(np.diag([0.004**2] * 3 + [0.02**2] * 3), (len(est), 1, 1))
    est = Trajectory(est.t_ns, est.p, est.q_xyzw, cov)
    ev = evaluate_trajectories(est, ref, EvaluationConfig(align="posyaw", rpe_delta=2, rpe_unit="f"))
    d = json.loads(json.dumps(ev.to_dict()))
    assert d["matched_poses"] == len(ev.association) == 320
    assert d["ate"]["translation_m"]["rmse"] == ev.ate.trans.rmse
    assert 0.02 < ev.ate.trans.rmse < 0.05  # sigma 0.02 per axis -> ~0.035 m
    assert [round(s["length_m"], 2) for s in d["segments"]] == [
        round(x, 2) for x in (s.length_m for s in ev.segments)
    ]
    assert len(ev.segments) == 5 and ev.rpe is not None and ev.rpe.unit == "f"
    # noise drawn from the covariance: the NEES is consistent
    assert ev.nees is not None and ev.nees.bounds_6[0] < ev.nees.mean < ev.nees.bounds_6[1]
    assert ev.alignment.yaw_deg() == pytest.approx(-np.degrees(1.2), abs=0.05)
    assert d["skipped"] == {}


def test_skipped_metrics_are_explained() -> None:
    est, ref = make_pair(n=100, seed=1)
    ev = evaluate_trajectories(est, ref, EvaluationConfig(align="sim3", rpe_delta=500.0, segments_m=(900.0,)))
    assert ev.rpe is None and "delta = 500 metres produced no pose pairs" in ev.skipped["rpe"]
    assert ev.segments == () and "no sub-trajectory of length 900 m fits" in ev.skipped["segments"]
    assert ev.nees is None and ev.skipped["nees"] == "the estimate carries no covariance"


def test_bad_config() -> None:
    with pytest.raises(EvaluationError, match="unknown alignment 'se2'"):
        EvaluationConfig(align="se2")
    with pytest.raises(EvaluationError, match="unknown RPE delta unit 'km'"):
        EvaluationConfig(rpe_unit="km")
