"""A stand-in estimator for the run loop's tests (tests only; the real one is tagvio.estimator).

It implements the estimator contract of DEVELOPING.md and checks what the pipeline feeds it: IMU
samples in time order, a frame only after an IMU sample at or after its time, frames in time
order. Its states are the synthetic truth (synthetic.pose) so that outputs can be checked exactly.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult
from tagvio.geometry.lie import se3_exp
from tagvio.io.calibration import SensorRig
from tagvio.io.records import ImuSample
from tagvio.io.tagmap import TagMap

from . import synthetic


class FakeEstimator:
    def __init__(
        self,
        rig: SensorRig,
        tag_map: TagMap | None,
        config: EstimatorConfig,
        *,
        on_frame: Callable[[int], None] | None = None,
        pose_error: Callable[[int], np.ndarray] | None = None,
        sigma6: np.ndarray | None = None,
    ) -> None:
        self.rig = rig
        self.tag_map = tag_map
        self.config = config
        self.on_frame = on_frame
        self.pose_error = pose_error  # frame index -> xi (6,): the state is truth @ Exp(xi)
        self.sigma6 = sigma6  # with it, covariance_newest() reports diag(sigma6**2) for the pose
        self.window: list[State] = []
        self.imu_t: list[int] = []
        self.frames: list[FrameMeasurements] = []
        self.counts: dict[str, int] = {"skipped_no_tags": 0, "corners": 0}
        self.initialized = False
        self.finished = False

    def add_imu(self, sample: ImuSample) -> None:
        assert not self.imu_t or sample.t_ns > self.imu_t[-1], "IMU out of order"
        self.imu_t.append(int(sample.t_ns))

    def add_frame(self, frame: FrameMeasurements) -> StepResult:
        if self.on_frame is not None:
            self.on_frame(len(self.frames))
        if self.rig.imu is not None and self.config.use_imu:
            assert self.imu_t and self.imu_t[-1] >= frame.t_ns, "frame fed before the IMU reached it"
        assert not self.frames or frame.t_ns > self.frames[-1].t_ns, "frames out of order"
        self.frames.append(frame)
        timing = {"build": 0.1, "optimize": 0.2, "marginalize": 0.05, "total": 0.4}
        if frame.n_tag_detections == 0:
            self.counts["skipped_no_tags"] += 1
            return StepResult(None, [], timing, "skipped: no tags", {})
        self.initialized = True
        T = synthetic.pose(frame.t_ns)
        if self.pose_error is not None:
            T = T @ se3_exp(self.pose_error(len(self.frames) - 1))
        s = State(frame.t_ns, T, np.zeros(3), np.zeros(3), np.zeros(3))
        self.window.append(s)
        marg = []
        if len(self.window) > self.config.batch_size:
            marg = [self.window.pop(0)]
        self.counts["corners"] += 4 * frame.n_tag_detections
        return StepResult(s, marg, timing, "ok", {"corners": 4 * frame.n_tag_detections})

    def covariance_newest(self) -> np.ndarray:
        if self.sigma6 is None:
            raise RuntimeError("no covariance")
        C = np.eye(15)
        C[:6, :6] = np.diag(self.sigma6**2)
        return C

    def finish(self) -> list[State]:
        self.finished = True
        out, self.window = self.window, []
        return out

    def static_parameters(self) -> StaticParameters:
        tags = {t.key: t.T_m_t for t in self.tag_map.tags} if self.tag_map is not None else {}
        return StaticParameters(
            {c.name: c.T_b_c for c in self.rig.cameras},
            tags,
            np.eye(4) if self.tag_map is not None else None,
            np.array([0.0, 0.0, -9.81]),
        )
