"""What the matching side keeps stays bounded by the live map, whatever the length of the run
(issue 18.4: the matching process grew ~70 KB a frame, 260 -> 570 MB over 300 s, because the map
kept a snapshot of every removed point). The visual frontend, the map, the delta tracker and the
estimator's mirror of the map (with the estimator's writes replayed as in the matching process)
run over a texture panned across the camera, which makes points leave all the time; at intervals
the number of entries of each container is checked against the live points (not RSS, not time)."""

from __future__ import annotations

import gc
import sys
from collections import deque
from pathlib import Path

import numpy as np

from tagvio.frontend.visual import VisualFrontend
from tagvio.geometry.camera import PinholeCamera
from tagvio.mapping.map import Map
from tagvio.mapping.mappoint import Observation, RemovalReason
from tagvio.pipeline.map_mirror import DeltaTracker, MapMirror, apply_ops

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "frontend"))
from frontend_synth import textured_image

W, H, STEP, FRAMES = 376, 240, 5, 150


def test_matching_side_containers_stay_bounded_by_the_live_map() -> None:
    cam = PinholeCamera(W, H, 230.0, 230.0, W / 2 - 0.5, H / 2 - 0.5)
    texture = textured_image((H, W + STEP * FRAMES), seed=4)
    m = Map(max_observations=16, max_history=8)
    fe = VisualFrontend(cam, "cam0", m)
    tracker, mirror = DeltaTracker(m), MapMirror(dead_memory_ns=1_000_000_000)
    rng = np.random.default_rng(0)
    sizes = []
    recent_ids: deque[set[int]] = deque(maxlen=8)  # ids reported since the last cut (0.35 s)
    for k in range(FRAMES):
        t = 50_000_000 * (k + 1)  # 20 Hz
        res = fe.process(np.ascontiguousarray(texture[:, STEP * k:STEP * k + W]), t)
        cand = res.point_ids[~res.has_position]
        p = rng.normal(size=(min(10, cand.size), 3)) + np.array([0.0, 0.0, 5.0])
        m.set_positions(cand[:10], p, t)  # the frontend "triangulates"
        mirror.apply(tracker.delta(t, {"cam0": res}))
        recent_ids.append(set(res.point_ids.tolist()))
        if k % 25 == 24:
            live, live_ids, tracks = len(m), set(m.snapshot().ids.tolist()), set(fe.track_ids.tolist())
            recent = set().union(*recent_ids)
            assert m.retired() == ()  # no snapshot of a removed point is kept
            assert len(m._journal) <= 2 * m.max_points
            assert set(tracker._known) <= live_ids  # the fallback's reference: live ids
            # the mirror: live points, and ids seen within the estimator's window (a track outlives
            # its point's removal; after dead_memory_ns the mirror takes it for live again)
            assert set(mirror._last) <= live_ids | recent and set(mirror._pos) <= set(mirror._last)
            assert set(fe._kf_obs) <= tracks  # keyframe observations of tracks only
            assert len(fe._poses) <= fe.config.max_poses
            held = sum(len(r.observations) + len(r.position_history) for r in m._points.values())
            assert held <= live * (m.max_observations + m.max_history)
            sizes.append((m.n_removed, live, len(mirror._dead)))
        # the estimator: refined positions, an outlier, the points that left its window
        seen = res.point_ids[res.has_position]
        mirror.set_positions(seen[:5], np.ones((min(5, seen.size), 3)), t)
        mirror.remove(seen[5:6], RemovalReason.OUTLIER)
        mirror.remove_older_than(t - 300_000_000)
        apply_ops(m, mirror.take_ops())
    removed, live, dead = zip(*sizes)
    # the run removed many more points than are live at any time: what is kept is not what was removed
    assert removed[-1] > 1.5 * max(live), sizes
    # the mirror's memory of dead ids spans dead_memory_ns of frame time (1 s), not the whole run (7.5 s)
    assert max(dead) < 0.5 * removed[-1], sizes
    # no removed point's observations are held anywhere (the archive kept them all)
    gc.collect()
    live_obs = sum(len(r.observations) + 1 for r in m._points.values())  # + each one's first
    held_obs = sum(1 for o in gc.get_objects() if isinstance(o, Observation))
    assert held_obs <= live_obs, (held_obs, live_obs)
