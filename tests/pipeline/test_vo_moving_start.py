"""``vo`` without any tag, started while moving, on the simulator's rendered images: the estimator
starts from the frontend's tracks and the IMU (tagvio.estimator.vi_init) and keeps the drift
small, with the real frontend triangulating new points afterwards."""

from __future__ import annotations

import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.io.records import ImuSample
from tagvio.mapping.map import Map
from tagvio.pipeline.vo import CameraFrame, VisualMeasurer, drive, vo_estimator
from tagvio.sim import generate, load_scenario

CAM = "cam0"


def test_vo_starts_moving_without_tags_and_keeps_drift_small() -> None:
    sc = load_scenario("no-tags", {"trajectory.static_s": 0.0, "trajectory.ramp_s": 0.0})
    rec = generate(sc, seed=0, duration_s=6.0)

    def items():  # type: ignore[no-untyped-def]
        j = 0
        for t in rec.frame_times_ns[CAM].tolist():
            while j < len(rec.imu.t_ns) and rec.imu.t_ns[j] <= t:
                yield ImuSample(int(rec.imu.t_ns[j]), rec.imu.gyro[j], rec.imu.accel[j])
                j += 1
            yield CameraFrame(int(t), {CAM: rec.render(CAM, int(t))}, {})

    m = Map()
    est = vo_estimator(rec.rig, None, EstimatorConfig(init_without_tags=True), m)
    out = list(drive(items(), est, VisualMeasurer(rec.rig, [CAM], m), "vo", threaded=False))
    assert est.counts["init_visual_inertial_without_tags"] == 1
    assert est.counts["init_still_imu_moving_image"] >= 1  # smooth motion: the IMU alone looked still
    assert est.counts["reinitializations"] == 0
    states = {s.t_ns: s.T_w_b for d in out for s in d.result.marginalized}
    states.update({s.t_ns: s.T_w_b for s in est.finish()})
    ts = sorted(states)
    assert (ts[0] - int(rec.frame_times_ns[CAM][0])) * 1e-9 < 2.0
    A = rec.pose_at(ts[0]) @ np.linalg.inv(states[ts[0]])  # the world is the first state's
    err = np.array([np.linalg.norm((A @ states[t])[:3, 3] - rec.pose_at(t)[:3, 3]) for t in ts])
    p_true = np.stack([rec.pose_at(t)[:3, 3] for t in ts])
    dist = float(np.sum(np.linalg.norm(np.diff(p_true, axis=0), axis=1)))
    # measured (8 s, seeds 0 / 1): ATE 0.8 / 1.5 mm, max 1.2 / 2.5 mm over 2.1 m
    assert dist > 1.0 and err.max() < 0.005 * dist, (err.max(), dist)
    assert m.state_counts().get("tracked", 0) > 0
