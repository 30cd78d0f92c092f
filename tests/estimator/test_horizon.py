"""The window's state (:class:`~tagvio.estimator.horizon.Horizon`), the one reset of the moving
horizon estimator and the measurement models' hooks, on simulated data: a divergence (corners
shifted by hundreds of pixels for a few frames) re-initializes the estimator, and nothing of the
old window survives it (no deferred or held output, no slot, no pending tag sighting), while every
state of the run is output exactly once, in time order."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, replace

import numpy as np
import pytest

from tagvio.estimator import EstimatorConfig, MovingHorizonEstimator
from tagvio.estimator.horizon import Horizon
from tagvio.estimator.imu import imu_through
from tagvio.estimator.measurements import BuiltFactor, ModelHooks
from tagvio.estimator.statics import StaticRegistry
from tagvio.estimator.types import FrameMeasurements, State
from tagvio.estimator.window import Window
from tagvio.io.records import ImuData, ImuSample
from tagvio.sim.recording import Recording, generate
from tagvio.sim.scenario import load_scenario

from ._helpers import frames_from, position_errors

SIGMA = 0.3


@pytest.fixture(scope="module")
def rec() -> Recording:
    return generate(load_scenario("default"), seed=1, duration_s=4.0)


def _shifted(frames: list[FrameMeasurements], first: int, n: int, shift_px: tuple[float, float]
             ) -> list[FrameMeasurements]:
    """Frames ``first`` .. ``first + n - 1`` with every corner shifted by ``shift_px``."""
    out = []
    for k, f in enumerate(frames):
        if first <= k < first + n:
            shift = np.asarray(shift_px)
            f = replace(f, tags={c: replace(m, detections=[replace(d, corners=d.corners + shift)
                                                            for d in m.detections])
                                 for c, m in f.tags.items()})
        out.append(f)
    return out


class _Recorder(ModelHooks):
    """A model without factors that counts the hooks the estimator calls."""

    name = "recorder"

    def __init__(self) -> None:
        self.calls: Counter[str] = Counter()
        self.leaving: list[int] = []

    def build(self, frame: FrameMeasurements, pose_key: int, T_w_b: np.ndarray, statics: StaticRegistry,
              counts: Counter[str]) -> list[BuiltFactor]:
        self.calls["build"] += 1
        return []

    def after_update(self, window: Window, t_ns: int, statics: StaticRegistry, counts: Counter[str]) -> None:
        self.calls["after_update"] += 1

    def before_marginalize(self, pose_key: int, window: Window, counts: Counter[str]) -> list[int]:
        self.leaving.append(pose_key)
        return []

    def reset(self) -> None:
        self.calls["reset"] += 1


@dataclass(frozen=True)
class _Reset:
    """A re-initialization: the horizon before (``old``; ``pending_before``: its pending outputs
    after the previous frame) and the new one (``new``), with what the new one held right then."""

    old: Horizon
    pending_before: int
    new: Horizon
    new_pending: int
    new_slots: int
    new_last_t_ns: int | None


def _run(est: MovingHorizonEstimator, imu: ImuData | None, frames: list[FrameMeasurements]
         ) -> tuple[list[State], list[_Reset]]:
    """Feed the run; the output states and the re-initializations."""
    out: list[State] = []
    resets: list[_Reset] = []
    k = 0
    pending_before = 0
    for f in frames:
        end = imu_through(imu.t_ns, k, f.t_ns) if imu is not None else 0
        for i in range(k, end):
            assert imu is not None
            est.add_imu(ImuSample(int(imu.t_ns[i]), imu.gyro[i], imu.accel[i]))
        k = max(k, end)
        before = est.horizon
        r = est.add_frame(f)
        if r.status.startswith("reinitialized"):
            h = est.horizon
            resets.append(_Reset(before, pending_before, h, h.pending_outputs, len(h.slots), h.last_t_ns))
        pending_before = est.horizon.pending_outputs
        out.extend(r.marginalized)
    out.extend(est.finish())
    return out, resets


@pytest.mark.parametrize("use_imu", [True, False])
def test_a_reset_after_divergence_leaves_no_stale_output_and_outputs_every_state_once(
    rec: Recording, use_imu: bool
) -> None:
    frames = _shifted(frames_from(rec.tag_detections), 60, 8, (300.0, -200.0))
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=use_imu, keyframe_interval_s=0.2)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg, keep_history=True)
    recorder = _Recorder()
    est.add_model(recorder)
    states, resets = _run(est, rec.imu if use_imu else None, frames)
    assert est.counts["divergences"] >= 1 and len(resets) == est.counts["reinitializations"]
    # non-keyframes awaited their output when the window diverged (the flush had work to do)
    assert max(r.pending_before for r in resets) > 0
    for r in resets:
        assert r.old.pending_outputs == 0 and r.old is not r.new  # flushed: every one was output
        assert (r.new_pending, r.new_slots, r.new_last_t_ns) == (0, 0, None)
        assert r.new.next_index >= r.old.next_index  # state keys stay unique over the run (history)
    assert recorder.calls["reset"] == len(resets)
    t = [s.t_ns for s in states]
    assert t == sorted(set(t))  # each state once, in time order
    assert len(states) == est.counts["states"] == len(est.history_slots)
    assert len({i for i, _ in est.history_slots}) == len(est.history_slots)
    # every state left the window through before_marginalize except those flushed at the end of a
    # segment and those of the frames before a (re)start (the retroactive start marginalizes them
    # together: they carry tag corners only, no model's variable)
    flushed = sum(len(r.old.slots) for r in resets) + len(est.horizon.slots)
    assert len(recorder.leaving) == len(states) - flushed - est.counts["prestart_states"]
    # after every update, not after a start (its optimization is not an update)
    assert recorder.calls["after_update"] == (est.counts["states"] - est.counts["initializations"]
                                              - est.counts["prestart_states"])
    assert recorder.calls["build"] == est.counts["states"] - est.counts["prestart_states"]
    # the restarted run tracks again: the states after the shifted frames are near the truth
    t_after = frames[75].t_ns
    late = [s for s in states if s.t_ns >= t_after]
    err = position_errors(late, rec.pose_at)
    print(f"use_imu {use_imu}: after the restart position error RMS {np.sqrt(np.mean(err**2)) * 1e3:.2f} mm, "
          f"max {np.max(err) * 1e3:.2f} mm")
    assert late and float(np.sqrt(np.mean(err**2))) < 0.005 and float(np.max(err)) < 0.02


def test_reset_restarts_the_run_segment(rec: Recording) -> None:
    """:meth:`MovingHorizonEstimator.reset` mid-run: the states not output yet come back, the next
    frames start anew (the tag model's pending sightings forgotten) and the estimates continue."""
    frames = frames_from(rec.tag_detections)
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=False, keyframe_interval_s=0.2)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    out: list[State] = []
    for f in frames[:40]:
        out.extend(est.add_frame(f).marginalized)
    h = est.horizon
    n_window, n_pending = len(h.slots), h.pending_outputs
    assert n_window > 0 and est.initialized
    flushed = est.reset(trust_window=True)
    assert len(flushed) == n_window + n_pending and h.pending_outputs == 0
    assert not est.initialized and est.horizon is not h and est.counts["reinitializations"] == 1
    out.extend(flushed)
    first = est.add_frame(frames[40])
    assert first.status == "ok: initialized" and est.horizon.slots[0][0] == h.next_index
    for f in frames[41:]:
        out.extend(est.add_frame(f).marginalized)
    out.extend(est.finish())
    t = [s.t_ns for s in out]
    assert t == sorted(set(t)) and len(out) == len(frames)
    plain = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)  # the same run without the reset
    ref = [s for f in frames for s in plain.add_frame(f).marginalized] + plain.finish()
    rms, rms_ref = (float(np.sqrt(np.mean(position_errors(x, rec.pose_at) ** 2))) for x in (out, ref))
    print(f"no IMU, reset at frame 40: position error RMS {rms * 1e3:.2f} mm, "
          f"without it {rms_ref * 1e3:.2f} mm")
    assert rms < 1.1 * rms_ref and rms_ref < 0.006


def test_reset_before_the_start_changes_nothing_but_the_count(rec: Recording) -> None:
    frames = frames_from(rec.tag_detections)[:5]
    cfg = EstimatorConfig(pixel_sigma_px=SIGMA, use_imu=False)
    est = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    assert est.reset(trust_window=True) == [] and est.counts["reinitializations"] == 1
    assert est.add_frame(frames[0]).status == "ok: initialized"
    ref = MovingHorizonEstimator(rec.rig, rec.tag_map, cfg)
    ref.add_frame(frames[0])
    for f in frames[1:]:
        a, b = est.add_frame(f), ref.add_frame(f)
        assert a.state is not None and b.state is not None
        np.testing.assert_array_equal(a.state.T_w_b, b.state.T_w_b)
