"""The retroactive start (:mod:`tagvio.estimator.prestart`): the frames before the estimator could
start (its only map tag comes into view after 4 s) get states, checked against the simulator's
ground truth, written in time order before the first state, and solved again by the full batch."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator, run_full_batch
from tagvio.estimator.types import FrameMeasurements
from tagvio.io.tagmap import TagMap
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors, rotation_errors_rad, run_mhe

MAP_TAG = ("tag36h11", 103)  # first in view about 4 s into the default scenario


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=3, duration_s=4.8)


def _setup(rec: Recording) -> tuple[TagMap, dict[int, float], list[FrameMeasurements], int]:
    """The map holds one tag; the others (tag36h11 only, so ids name them) are estimated."""
    tag_map = TagMap(tuple(t for t in rec.tag_map.tags if t.key == MAP_TAG))
    sizes = {t.tag_id: t.size for t in rec.tag_map.tags if t.family == "tag36h11"}
    frames = []
    for f in frames_from(rec.tag_detections):
        tags = {c: replace(m, detections=tuple(d for d in m.detections if d.family == "tag36h11"))
                for c, m in f.tags.items()}
        frames.append(FrameMeasurements(f.t_ns, tags))
    first = min(f.t_ns for f in frames for m in f.tags.values() for d in m.detections
                if (d.family, int(d.tag_id)) == MAP_TAG)
    return tag_map, sizes, frames, first


def _aligned_errors_m(states: list, rec: Recording) -> np.ndarray:  # type: ignore[type-arg]
    """Position errors (m) after the rigid alignment of all ``states`` to the truth (Kabsch):
    the shape of the trajectory, free of the world frame's error (one small map tag's)."""
    p = np.stack([s.T_w_b[:3, 3] for s in states])
    q = rec.pose_at(np.array([s.t_ns for s in states]))[:, :3, 3]
    pc, qc = p - p.mean(0), q - q.mean(0)
    U, _, Vt = np.linalg.svd(pc.T @ qc)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return np.asarray(np.linalg.norm(pc @ R.T - qc, axis=1))


def _config(sizes: dict[int, float], **kw: object) -> EstimatorConfig:
    return EstimatorConfig(use_imu=False, tag_sizes_m=sizes, **kw)  # type: ignore[arg-type]


def test_frames_before_the_map_tag_get_states_that_match_ground_truth(rec: Recording) -> None:
    tag_map, sizes, frames, first = _setup(rec)
    t0 = frames[0].t_ns
    assert (first - t0) * 1e-9 > 3.0  # the map tag is seen late: the start waits seconds
    early = [f.t_ns for f in frames if f.t_ns < first and f.n_tag_detections]
    # without the buffer those frames get no state
    est0 = MovingHorizonEstimator(rec.rig, tag_map, _config(sizes, prestart_buffer_s=0.0))
    states0, _ = run_mhe(est0, None, frames)
    assert not [s for s in states0 if s.t_ns < first]
    est = MovingHorizonEstimator(rec.rig, tag_map, _config(sizes))
    states, results = run_mhe(est, None, frames)
    t = [s.t_ns for s in states]
    assert t == sorted(t) and len(set(t)) == len(t)  # every state once, in time order
    pre = [s for s in states if s.t_ns < first]
    assert len(pre) >= 0.95 * len(early)
    assert est.counts["prestart_states"] == len(pre)
    # the early states are in the map's world (the tags placed from the poses, jointly refined):
    # as far from the truth as the later ones (the world of one 0.2 m map tag is ~2 cm off) ...
    e_pre = position_errors(pre, rec.pose_at)
    r_pre = rotation_errors_rad(pre, rec.pose_at)
    post = [s for s in states if s.t_ns >= first]
    e_post = position_errors(post, rec.pose_at)
    assert e_pre.max() < 0.04 and np.median(e_pre) < 1.5 * np.median(e_post), (e_pre.max(), np.median(e_post))
    assert np.degrees(r_pre.max()) < 1.0
    # ... and, the whole trajectory rigidly aligned (gauge-free), near the truth: this run with
    # every tag in the map (known) has 11 mm at most, 4 mm median; the early states 19 / 7 mm
    e_shape = _aligned_errors_m(states, rec)[: len(pre)]
    assert e_shape.max() < 0.025 and np.median(e_shape) < 0.01, (e_shape.max(), np.median(e_shape))
    # they are written at the start, before any later state (step results in time order)
    first_out = next(k for k, r in enumerate(results) if r.marginalized)
    assert results[first_out].marginalized[0].t_ns == pre[0].t_ns
    # the tags placed from the early frames are estimated tags of the run
    assert est.counts["prestart_tags_placed"] > 0
    assert len(est.static_parameters().estimated_tags) >= est.counts["prestart_tags_placed"]


def test_full_batch_solves_the_early_frames_too(rec: Recording) -> None:
    tag_map, sizes, frames, first = _setup(rec)
    res = run_full_batch(rec.rig, tag_map, None, frames, _config(sizes))
    t = [s.t_ns for s in res.states]
    assert t == sorted(t)
    pre = [s for s in res.states if s.t_ns < first]
    early = [f for f in frames if f.t_ns < first and f.n_tag_detections]
    assert len(pre) >= 0.95 * len(early)
    # as good as the moving horizon estimator with every tag in the map (11 mm at most)
    assert _aligned_errors_m(res.states, rec)[: len(pre)].max() < 0.015
    assert position_errors(pre, rec.pose_at).max() < 0.04


def test_frames_beyond_the_bound_are_counted(rec: Recording) -> None:
    tag_map, sizes, frames, first = _setup(rec)
    est = MovingHorizonEstimator(rec.rig, tag_map, _config(sizes, prestart_buffer_s=1.0))
    states, _ = run_mhe(est, None, frames)
    early = [f.t_ns for f in frames if f.t_ns < first and f.n_tag_detections]
    kept = [t for t in early if early[-1] - t <= 1_000_000_000]
    assert est.counts["prestart_frames_beyond_bound"] == len(early) - len(kept)
    assert est.counts["prestart_frames_buffered"] == len(early)
    pre = [s for s in states if s.t_ns < first]
    assert min(s.t_ns for s in pre) >= kept[0]


def test_prestart_buffer_s_must_be_non_negative() -> None:
    from tagvio.errors import ConfigError

    msg = r"^estimator.prestart_buffer_s must be a number of seconds >= 0, got -1$"
    with pytest.raises(ConfigError, match=msg):
        EstimatorConfig(prestart_buffer_s=-1)


def test_with_an_imu_the_early_states_are_joined_by_imu_factors() -> None:
    rec = generate(load_scenario("default"), seed=3, duration_s=4.8)
    tag_map, sizes, frames, first = _setup(rec)
    est = MovingHorizonEstimator(rec.rig, tag_map, EstimatorConfig(tag_sizes_m=sizes))
    states, _ = run_mhe(est, rec.imu, frames)
    pre = [s for s in states if s.t_ns < first]
    early = [f for f in frames if f.t_ns < first and f.n_tag_detections]
    assert len(pre) >= 0.95 * len(early)
    # the trajectory's shape (rigidly aligned): measured 2.4 mm at most, 0.7 mm median
    e = _aligned_errors_m(states, rec)[: len(pre)]
    assert e.max() < 0.006 and np.median(e) < 0.002, (e.max(), np.median(e))
    # velocities from the IMU chain (the walk's poses alone give none)
    gt = rec.ground_truth
    t = np.array([s.t_ns for s in pre])
    v_true = np.stack([np.interp(t, gt.t_ns, gt.v_w_b[:, k]) for k in range(3)], axis=1)
    dv = np.linalg.norm(np.stack([s.v_w_b for s in pre]) - v_true, axis=1)
    assert np.median(dv) < 0.02 and dv.max() < 0.06, (np.median(dv), dv.max())


def test_tagslam_case_2_frames_before_the_map_tag_get_states(tagslam_case) -> None:  # type: ignore[no-untyped-def]
    """TagSLAM's test_2: the map tag 306 comes into cam0's view ~20 s in, cam1's pose on the rig is
    unknown (found from the data after the start); the frames before see tags estimated later.
    Their states (none without the buffer) agree with TagSLAM's solution."""
    from tagvio.io.bag import BagSource, BagTopics
    from tagvio.io.tagmap import TagSpec

    from ._tagslam import tagslam_detections, tagslam_rig

    case = tagslam_case(2)
    dets = tagslam_detections(case, {"cam0": "/stereo/left/tags", "cam1": "/stereo/right/tags"})
    frames = [f for f in frames_from(dets) if f.n_tag_detections]
    k0 = next(k for k, f in enumerate(frames)
              if "cam0" in f.tags and any(d.tag_id == 306 for d in f.tags["cam0"].detections))
    frames = frames[max(k0 - 150, 0): k0 + 60]
    first = frames[min(150, k0)].t_ns
    tags = TagMap((TagSpec("tag36h11", 306, 0.16, np.eye(4)),))  # tagslam.yaml: tag 306 at the origin
    cfg = EstimatorConfig(extrinsics_unknown=("cam1",), use_imu=False, tag_size_m=0.16)
    rig = tagslam_rig(case)
    est0 = MovingHorizonEstimator(rig, tags, replace(cfg, prestart_buffer_s=0.0))
    states0, _ = run_mhe(est0, None, frames)
    assert not [s for s in states0 if s.t_ns < first]
    est = MovingHorizonEstimator(rig, tags, cfg)
    states, _ = run_mhe(est, None, frames)
    t = [s.t_ns for s in states]
    assert t == sorted(t)
    known = set(est.static_parameters().tags)
    early = [f.t_ns for f in frames if f.t_ns < first
             and any((d.family, int(d.tag_id)) in known for m in f.tags.values() for d in m.detections)]
    pre = [s for s in states if s.t_ns < first]
    assert len(pre) >= 0.95 * len(early), (len(pre), len(early))
    # against TagSLAM's poses of the rig (its estimate, not ground truth), unaligned: same map frame
    gt = BagSource(case / "reference.bag", topics=BagTopics(imu="", images={}, tags={},
                                                           ground_truth="/tagslam/odom/body_rig")).ground_truth()
    assert gt is not None
    d = []
    for s in pre:
        k = int(np.argmin(np.abs(gt.t_ns - s.t_ns)))
        if abs(int(gt.t_ns[k]) - s.t_ns) < 10_000_000:
            d.append(np.linalg.norm(gt.p_w_b[k] - s.T_w_b[:3, 3]))
    assert len(d) > 0.5 * len(pre)
    # measured 11 mm median, 13 mm at most on this slice (TagSLAM moves its map tag's prior)
    assert np.median(d) < 0.02 and np.max(d) < 0.03, (np.median(d), np.max(d))
