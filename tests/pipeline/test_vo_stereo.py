"""Stereo visual odometry end to end on the simulator's rendered EuRoC pair (tagvio.pipeline.vo
with cam0 and cam1): both views of each point enter the estimator at every state."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from tagvio.estimator.config import EstimatorConfig
from tagvio.frontend.tags import TagDetector
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.pipeline.vo import CameraFrame, VisualMeasurer, drive, vo_estimator
from tagvio.sim import generate, load_scenario

DURATION_S = 1.5
CAMS = ("cam0", "cam1")


@pytest.fixture(scope="module")
def data():  # type: ignore[no-untyped-def]
    rec = generate(load_scenario("stereo"), seed=0, duration_s=DURATION_S)
    det = TagDetector(families=tuple(sorted({t.family for t in rec.tag_map.tags})))
    frames = []
    for t in rec.frame_times_ns["cam0"].tolist():
        imgs = {c: rec.render(c, int(t)) for c in CAMS}
        frames.append((int(t), imgs, {c: det.detect(imgs[c], int(t), c) for c in CAMS}))
    return rec, frames


def _items(rec, frames) -> Iterator[ImuSample | CameraFrame]:  # type: ignore[no-untyped-def]
    imu = rec.imu
    j = 0
    for t, imgs, tags in frames:
        while j < len(imu.t_ns) and imu.t_ns[j] <= t:
            yield ImuSample(int(imu.t_ns[j]), imu.gyro[j], imu.accel[j])
            j += 1
        yield CameraFrame(t, imgs, tags)


def _run(data, cams: tuple[str, ...]):  # type: ignore[no-untyped-def]
    rec, frames = data
    m = Map()
    est = vo_estimator(rec.rig, rec.tag_map, EstimatorConfig(), m)
    meas = VisualMeasurer(rec.rig, list(cams), m)
    sub = [(t, {c: imgs[c] for c in cams}, {c: tags[c] for c in cams}) for t, imgs, tags in frames]
    out = list(drive(_items(rec, sub), est, meas, "vo"))
    states = {s.t_ns: s.T_w_b for d in out for s in d.result.marginalized}
    states.update({s.t_ns: s.T_w_b for s in est.finish()})
    ts = sorted(states)
    err = np.array([np.linalg.norm(states[t][:3, 3] - rec.pose_at(t)[:3, 3]) for t in ts])
    return est, meas, out, err


@pytest.mark.slow
def test_stereo_vo_uses_both_views_at_every_state(data) -> None:  # type: ignore[no-untyped-def]
    """``vo`` (tags for the start only) while the rig stands still for the first 1.5 s: cam0
    alone has no parallax, triangulates nothing and adds no map point observation; with cam1 the
    points are triangulated from the first initialized frame, and from then on every frame gives
    each cam0 point its cam1 observation too (measured 183-190 per frame). ATE measured 1.9 mm
    with both cameras, 4.2 mm with cam0 alone."""
    est, meas, out, err = _run(data, CAMS)
    shared = []
    for d in out:
        p = d.measurements.points
        r0, r1 = p["cam0"], p["cam1"]
        both = np.intersect1d(r0.point_ids[r0.has_position], r1.point_ids[r1.has_position])
        shared.append(both.size)
    first = next(k for k, n in enumerate(shared) if n > 0)  # the estimator's start (tags)
    assert first < 10 and min(shared[first:]) > 30, shared
    c = est.counts
    assert c["reinitializations"] == 0
    assert c["vo_stereo_triangulated"] > 100
    tot = meas.totals()
    assert tot["stereo_found"] > 0.8 * (tot["stereo_found"] + tot["stereo_lost_klt"] + tot["stereo_epipolar"])
    ate = float(np.sqrt(np.mean(err**2)))
    est_m, meas_m, _, err_m = _run(data, ("cam0",))
    assert "stereo_found" not in meas_m.totals() and est_m.counts["vo_stereo_triangulated"] == 0
    ate_m = float(np.sqrt(np.mean(err_m**2)))
    assert est_m.counts["vo_observations"] == 0 and c["vo_observations"] > 5000
    assert ate < 0.003 and ate < 0.6 * ate_m, (ate, ate_m)
