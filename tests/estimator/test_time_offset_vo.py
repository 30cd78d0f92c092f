"""Camera-IMU time offset with map points: each track's pixel is moved to the state's time by the
offset's estimate and the track's image velocity (the map point factors are gtsam's C++
projection factors without a time term)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

import tagvio.estimator.landmarks as landmarks
from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator
from tagvio.estimator.landmark_obs import shift_by_time_offset
from tagvio.estimator.landmarks import MapPointModel
from tagvio.estimator.types import FrameMeasurements
from tagvio.mapping.map import Map
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import position_errors, run_mhe, tracked_points

TRUE_OFFSET_S = 0.005


def test_pixels_move_back_by_the_offset_along_their_image_velocity() -> None:
    ids0 = np.array([4, 7, 9], dtype=np.int64)
    uv0 = np.array([[100.0, 50.0], [200.0, 60.0], [300.0, 70.0]])
    ids = np.array([9, 4, 11], dtype=np.int64)  # 7 lost, 11 new
    uv = np.array([[302.0, 69.0], [100.0, 54.0], [10.0, 10.0]])
    t0, t1 = 1_000_000_000, 1_050_000_000  # 50 ms apart
    out = shift_by_time_offset((t0, ids0, uv0), t1, ids, uv, 0.005)
    # velocity (px/s) * 5 ms: 9 -> (40, -20) px/s -> (0.2, -0.1); 4 -> (0, 80) px/s -> (0, 0.4)
    np.testing.assert_allclose(out, [[301.8, 69.1], [100.0, 53.6], [10.0, 10.0]])
    assert shift_by_time_offset(None, t1, ids, uv, 0.005) is uv  # no previous frame: as measured
    assert shift_by_time_offset((t1, ids0, uv0), t1, ids, uv, 0.005) is uv  # not after it


@pytest.fixture(scope="module")
def rec() -> Recording:
    scen = load_scenario("default")
    scen = replace(scen, cameras=tuple(replace(c, time_offset_s=TRUE_OFFSET_S) for c in scen.cameras))
    return generate(scen, seed=3, duration_s=5.0)


def _frames(rec: Recording, m: Map) -> list[FrameMeasurements]:
    """The simulator's tag detections plus map point tracks as the frontend gives them, both from
    the images taken at t + offset (0.2 px track noise; map positions within 1 cm of the truth)."""
    cal = rec.rig.cameras[0]
    rng = np.random.default_rng(5)
    n = len(rec.landmarks_w)
    ids_map = m.add_candidates(int(rec.frame_times_ns["cam0"][0]), cal.name, np.zeros((n, 2)))
    m.set_positions(ids_map, rec.landmarks_w + rng.normal(0.0, 0.01, (n, 3)), 0)
    tags = {int(msg.t_ns): msg for msg in rec.tag_detections[cal.name]}
    out = []
    for t in rec.frame_times_ns[cal.name].tolist():
        exposure = rec.pose_at(int(t + TRUE_OFFSET_S * 1e9))  # the image is taken at t + offset
        res = tracked_points(rec, m, ids_map, int(t), exposure, rng, 0.2, 120)
        out.append(FrameMeasurements(int(t), {cal.name: tags[int(t)]} if int(t) in tags else {},
                                     {cal.name: res}))
    return out


def _run(rec: Recording) -> tuple[float, float]:
    """ATE (m) and the estimated offset (s) of a tags + map points run estimating the offset."""
    cfg = EstimatorConfig(pixel_sigma_px=0.3, estimate_time_offset=True)
    m = Map()
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    est.add_model(MapPointModel(m, cfg))
    states, _ = run_mhe(est, rec.imu, _frames(rec, m))
    assert est.counts["vo_observations"] > 5000
    ate = float(np.sqrt(np.mean(position_errors(states, rec.pose_at) ** 2)))
    return ate, est.static_parameters().time_offset_s["cam0"]


def test_map_points_agree_with_the_tags_on_the_offset(rec: Recording,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """5 ms true offset: with the shift the run finds it and tracks as well as the tags alone do;
    without (the pixels taken as of the state's time) the many map point observations pull the
    poses 5 ms along the motion and the offset off."""
    ate, td = _run(rec)
    monkeypatch.setattr(landmarks, "shift_by_time_offset", lambda prev, t, ids, uv, t_d: uv)
    ate_raw, td_raw = _run(rec)
    print(f"with the shift: ATE {ate * 1e3:.3f} mm, t_d {td * 1e3:.3f} ms; without: ATE "
          f"{ate_raw * 1e3:.3f} mm, t_d {td_raw * 1e3:.3f} ms")
    assert td == pytest.approx(TRUE_OFFSET_S, abs=5e-4)
    assert abs(td_raw - TRUE_OFFSET_S) > 2 * abs(td - TRUE_OFFSET_S)
    assert ate < 0.8 * ate_raw
