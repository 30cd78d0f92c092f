"""Zero-velocity updates (tagvio.estimator.zupt): rest is detected only where the IMU and the
images agree, and a start at rest without tags no longer drifts while the body waits."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.imu import ImuBuffer
from tagvio.estimator.landmarks import MapPointModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements
from tagvio.estimator.zupt import MIN_MATCHES, StillnessDetector, image_motion_px
from tagvio.frontend.messages import FrontendResult
from tagvio.io.records import ImuData, ImuSample, TagDetection, TagDetectionsMessage
from tagvio.mapping.map import Map
from tagvio.sim import generate, load_scenario

from ._helpers import tracked_points

G = 9.81


def _result(t_ns: int, ids: np.ndarray, uv: np.ndarray) -> FrontendResult:
    n = ids.size
    return FrontendResult(t_ns, "cam0", ids.astype(np.int64), uv, uv / 450.0, np.zeros(n, bool),
                          np.zeros(0, np.int64), False, "none", "ok", {}, {})


def _frame(t_ns: int, ids: np.ndarray, uv: np.ndarray,
           tags: tuple[TagDetection, ...] = ()) -> FrameMeasurements:
    msgs = {"cam0": TagDetectionsMessage(t_ns, "cam0", tags)} if tags else {}
    return FrameMeasurements(t_ns, msgs, {"cam0": _result(t_ns, ids, uv)} if ids.size else {})


def _points(frame: FrameMeasurements):  # type: ignore[no-untyped-def]
    from tagvio.estimator.zupt import _frame_points

    return _frame_points(frame)


def test_image_motion_is_the_median_over_tracks_and_tag_corners() -> None:
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 700, (12, 2))
    ids = np.arange(12)
    shift = np.zeros((12, 2))
    shift[:, 0] = np.arange(12) * 0.1  # 0.0 .. 1.1 px
    a = _points(_frame(0, ids, uv))
    b = _points(_frame(1, ids[::-1], (uv + shift)[::-1]))  # order does not matter, ids do
    assert image_motion_px(a, b) == pytest.approx(np.median(np.arange(12) * 0.1))
    # fewer common image points than MIN_MATCHES: no evidence
    few = _points(_frame(1, ids[: MIN_MATCHES - 1], uv[: MIN_MATCHES - 1]))
    assert image_motion_px(a, few) is None
    # tag corners count as image points, by family, id and corner
    c = np.array([[10.0, 10.0], [50.0, 10.0], [50.0, 50.0], [10.0, 50.0]])
    tags0 = (TagDetection("tag36h11", 1, c), TagDetection("tag36h11", 2, c + 100))
    dx = np.array([2.0, 0.0])
    tags1 = (TagDetection("tag36h11", 1, c + dx), TagDetection("tag36h11", 2, c + 100 + dx))
    e, e2 = np.zeros(0, np.int64), np.zeros((0, 2))
    m = image_motion_px(_points(_frame(0, e, e2, tags0)), _points(_frame(1, e, e2, tags1)))
    assert m == pytest.approx(2.0)
    other_family = (TagDetection("tag25h9", 1, c), TagDetection("tag25h9", 2, c + 100))
    assert image_motion_px(_points(_frame(0, e, e2, tags0)), _points(_frame(1, e, e2, other_family))) is None


def _imu(accel_std: float, accel_offset: float = 0.0) -> ImuBuffer:
    """1 s of IMU at rest: gravity's specific force plus zero-mean noise of ``accel_std`` (a
    vibrating platform) and a constant ``accel_offset`` (m/s^2, along x: accelerating)."""
    rng = np.random.default_rng(1)
    t = np.arange(0, int(1e9), int(5e6), dtype=np.int64)
    acc = np.tile([accel_offset, 0.0, G], (t.size, 1)) + rng.normal(0.0, accel_std, (t.size, 3))
    gyro = rng.normal(0.0, 0.002, (t.size, 3))
    buf = ImuBuffer()
    buf.add_data(ImuData(t, gyro, acc))
    return buf


def test_rest_needs_a_still_image_a_slow_estimate_and_gravity_alone() -> None:
    uv = np.random.default_rng(2).uniform(0, 700, (30, 2))
    ids = np.arange(30)
    f0, f1 = _frame(int(0.90e9), ids, uv), _frame(int(0.95e9), ids, uv + 0.05)
    moved = _frame(int(0.95e9), ids, uv + np.array([1.0, 0.0]))

    def still(imu: ImuBuffer, second: FrameMeasurements, speed: float = 0.0) -> bool:
        det = StillnessDetector(0.3, 0.1)
        rest = np.array([0.0, 0.0, G])  # level, no bias
        first = det.still(imu, f0, speed, rest)  # nothing to compare the first frame with
        assert first is False
        return det.still(imu, second, speed, rest)

    assert still(_imu(0.02), f1) is True
    assert still(_imu(1.0), f1) is True  # vibrating at rest (EuRoC's MAV with its rotors on)
    assert still(_imu(0.02), moved) is False  # constant velocity: the IMU alone looks still
    assert still(_imu(0.02), f1, speed=0.5) is False  # the estimate moves: a far scene, slow forward
    assert still(_imu(0.02, accel_offset=1.5), f1) is False  # accelerating (horizontally)
    # without image evidence (no common points) there is no update
    assert still(_imu(0.02), _frame(int(0.95e9), ids + 100, uv)) is False


@pytest.fixture(scope="module")
def resting():  # type: ignore[no-untyped-def]
    """The no-tags scene: still for its first 2 s (accelerometer bias drawn per seed)."""
    return generate(load_scenario("no-tags"), seed=3, duration_s=2.0)


def _run_at_rest(rec, zupt: bool) -> tuple[float, int]:  # type: ignore[no-untyped-def]
    """The estimator started without tags on tracks of the scene's points (0.1 px noise) as the
    frontend gives them at rest; returns the position error at the end and the update count."""
    cal = rec.rig.cameras[0]
    cfg = EstimatorConfig(init_without_tags=True, zero_velocity_updates=zupt)
    m = Map()
    est = MovingHorizonEstimator(rec.rig, None, cfg)
    est.add_model(MapPointModel(m, cfg))
    rng = np.random.default_rng(4)
    n_lm = len(rec.landmarks_w)
    ids_map = m.add_candidates(int(rec.frame_times_ns["cam0"][0]), cal.name, np.zeros((n_lm, 2)))
    j = 0
    for t in rec.frame_times_ns["cam0"].tolist():
        while j < len(rec.imu.t_ns) and rec.imu.t_ns[j] <= t:
            est.add_imu(ImuSample(int(rec.imu.t_ns[j]), rec.imu.gyro[j], rec.imu.accel[j]))
            j += 1
        res = tracked_points(rec, m, ids_map, int(t), rec.pose_at(int(t)), rng, 0.1, 150)
        est.add_frame(FrameMeasurements(int(t), {}, {cal.name: res}))
    states = est.finish()
    assert est.counts["initializations"] == 1
    first, last = states[0], states[-1]
    # the world is the first pose (gravity-aligned): compare the displacement since then
    d_est = last.T_w_b[:3, 3] - first.T_w_b[:3, 3]
    d_true = rec.pose_at(last.t_ns)[:3, 3] - rec.pose_at(first.t_ns)[:3, 3]
    return float(np.linalg.norm(d_est - d_true)), int(est.counts["zero_velocity_updates"])


def test_a_start_at_rest_without_tags_holds_still(resting) -> None:  # type: ignore[no-untyped-def]
    err, n = _run_at_rest(resting, zupt=True)
    err_off, n_off = _run_at_rest(resting, zupt=False)
    assert n_off == 0 and n >= 25  # of ~35 states after the start (measured 34)
    assert err < 0.001  # m; measured 0.04 mm (seeds 0, 1: 0.09, 0.05 mm)
    assert err_off > 0.01  # measured 22.5 mm without the updates (seeds 0, 1: 11.8, 65.0 mm)


_TIE = """
import numpy as np
from tagvio.estimator.zupt import image_motion_px
ids = np.arange(10, dtype=np.int64)
uv = np.zeros((10, 2))
a = {"cam0": (ids, uv, {}), "cam1": (ids, uv, {})}
b = {"cam0": (ids, uv + [1.0, 0.0], {}), "cam1": (ids, uv + [3.0, 0.0], {})}
print(image_motion_px(a, b))
"""


def test_two_cameras_tied_give_the_same_motion_in_every_process() -> None:
    """Issue 18.7: with as many points in both cameras, the camera chosen must not depend on the
    set order of their names (string hashes differ from process to process): cam0, in name order."""
    import os
    import subprocess
    import sys

    out = set()
    for seed in range(6):
        env = {**os.environ, "PYTHONHASHSEED": str(seed)}
        res = subprocess.run([sys.executable, "-c", _TIE], env=env, capture_output=True, text=True,
                             check=True)
        out.add(res.stdout.strip())
    assert out == {"1.0"}
