"""Both IPPE poses of a new tag and the joint choice (estimator/tag_hypotheses.py), on a simulated
far-tag case: small tags seen nearly head-on from a camera that hardly moves."""

from __future__ import annotations

import numpy as np

from tagvio.estimator.tag_hypotheses import BRANCH_DEG, Hypothesis, choose_jointly, decided, tag_hypotheses
from tagvio.geometry.camera import PinholeCamera
from tagvio.geometry.lie import se3_exp
from tagvio.io.tagmap import tag_corners

CAM = PinholeCamera(640, 480, 450.0, 450.0, 320.0, 240.0)
SIZE = 0.16


def _tag(x: float, tilt: float, z: float = 2.0) -> np.ndarray:
    """A tag ``z`` m ahead (the camera at the origin looks along +z), facing it, tilted about y."""
    flip = se3_exp(np.array([np.pi, 0.0, 0.0, 0.0, 0.0, 0.0]))
    T = se3_exp(np.array([0.0, tilt, 0.0, 0.0, 0.0, 0.0])) @ flip
    T[:3, 3] = [x, 0.0, z]
    return T


def _seen(T_w_c: np.ndarray, T_w_t: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    T = np.linalg.inv(T_w_c) @ T_w_t
    uv, ok = CAM.project(tag_corners(SIZE) @ T[:3, :3].T + T[:3, 3])
    assert ok.all()
    return uv + rng.normal(0.0, noise, uv.shape)


def _angle_deg(A: np.ndarray, B: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(A[:3, :3].T @ B[:3, :3]) - 1) / 2, -1, 1))))


def _camera(x: float, yaw: float = 0.0) -> np.ndarray:
    T = se3_exp(np.array([0.0, yaw, 0.0, 0.0, 0.0, 0.0]))
    T[:3, 3] = [x, 0.0, 0.0]
    return T


def test_a_far_tag_keeps_both_poses_until_a_frame_decides() -> None:
    rng = np.random.default_rng(3)
    tags = {"a": _tag(-0.3, 0.15), "b": _tag(0.3, -0.1)}  # 36 px at 2 m, nearly head-on
    hyps = {}
    for k, T in tags.items():  # three sightings 1 cm apart: 0.3 deg of parallax at 2 m
        sightings = [(CAM, _seen(_camera(0.01 * j), T, rng, 0.2), _camera(0.01 * j)) for j in range(3)]
        hyps[k] = tag_hypotheses(sightings, SIZE, 5.0)
        assert len(hyps[k]) == 2 and all(h.rms_px < 1.0 for h in hyps[k])  # both poses fit
        assert not decided(hyps[k], 1.0)  # the sightings cannot tell them apart
        assert _angle_deg(hyps[k][0].T_w_t, hyps[k][1].T_w_t) > BRANCH_DEG  # the other branch
    # make the first hypothesis of each the wrong one: only the frame can then choose right
    right = {}
    for k, T in tags.items():
        hyps[k].sort(key=lambda h: -_angle_deg(h.T_w_t, T))
        right[k] = hyps[k][1].T_w_t
    T_w_c = _camera(1.5, -0.35)  # a frame 1.5 m aside, turned towards the tags, sees both
    frame = [(k, CAM, "cam0", _seen(T_w_c, T, rng, 0.2)) for k, T in tags.items()]
    chosen = choose_jointly(hyps, frame, {"a": SIZE, "b": SIZE}, 5.0)
    for k in tags:
        assert np.allclose(chosen[k], right[k]), k


def test_sightings_that_rule_out_one_branch_decide() -> None:
    """A tag close by and tilted (the other branch does not fit): decided from 3 sightings."""
    rng = np.random.default_rng(4)
    T = _tag(0.0, 0.6, z=0.5)
    sightings = [(CAM, _seen(_camera(0.01 * j), T, rng, 0.3), _camera(0.01 * j)) for j in range(3)]
    hyps = tag_hypotheses(sightings, SIZE, 5.0)
    assert decided(hyps, 1.0) and _angle_deg(hyps[0].T_w_t, T) < 2.0
    assert not decided([Hypothesis(hyps[0].T_w_t, 0.3, 2)], 1.0)  # too few sightings
    assert decided([Hypothesis(T, 0.3, 3), Hypothesis(T, 1.0, 3)], 0.5)  # 12 (1 - 0.09) / 0.25 >= 25
    assert not decided([Hypothesis(T, 0.3, 3), Hypothesis(T, 1.0, 3)], 1.0)
