"""The odometry topic of a run (``source.topics.odometry``) on the frames: each frame gets the
body's odometry pose ``T_o_b`` at its time, interpolated between the two odometry poses around it
(rotation by slerp, translation linearly), as ``FrameMeasurements.odometry``; the estimator turns
consecutive ones into relative-pose factors (:mod:`tagvio.estimator.odometry`).

A frame outside the odometry's time span, or in a hole between two odometry messages longer than
``MAX_GAP_S``, gets none (no factor to or from its state) and is counted (``frames_without``).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import replace
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.lie import se3_interpolate
from tagvio.io.trajectory import Trajectory
from tagvio.pipeline.measure import MeasuredFrame

__all__ = ["MAX_GAP_S", "OdometryTrack", "with_odometry"]

FloatArray = NDArray[np.float64]
MAX_GAP_S = 0.5  # s: longer holes in the odometry give no pose in between

Item = TypeVar("Item")


class OdometryTrack:
    """Odometry poses ``T_o_b`` (a trajectory in the odometry frame ``o``) for the frames of a run."""

    def __init__(self, traj: Trajectory) -> None:
        self.t_ns = np.asarray(traj.t_ns, dtype=np.int64)
        self.T = traj.matrices()
        self.frames_with = 0
        self.frames_without = 0

    def at(self, t_ns: int) -> FloatArray | None:
        """``T_o_b`` at ``t_ns``, or None outside the span or in a hole longer than ``MAX_GAP_S``."""
        ts = self.t_ns
        if ts.size < 2 or t_ns < ts[0] or t_ns > ts[-1]:
            return None
        k = int(np.searchsorted(ts, t_ns, side="right"))
        if k >= ts.size:  # exactly the last stamp
            return np.asarray(self.T[-1])
        t0, t1 = int(ts[k - 1]), int(ts[k])
        if (t1 - t0) * 1e-9 > MAX_GAP_S:
            return None
        return np.asarray(se3_interpolate(self.T[k - 1], self.T[k], (t_ns - t0) / (t1 - t0)))

    def attach(self, item: Item) -> Item:
        """A measured frame with its odometry pose (anything else unchanged)."""
        if not isinstance(item, MeasuredFrame):
            return item
        T = self.at(item.measurements.t_ns)
        if T is None:
            self.frames_without += 1
            return item
        self.frames_with += 1
        return replace(item, measurements=replace(item.measurements, odometry=T))  # type: ignore[return-value]


def with_odometry(items: Iterator[Item], track: OdometryTrack | None,
                  notes: list[str] | None = None) -> Iterator[Item]:
    """The measurement stream with the odometry poses on its frames (``items`` itself without a
    track); at its end a line on the frames left without one goes to ``notes``."""
    if track is None:
        return items
    return _attached(items, track, notes)


def _attached(items: Iterator[Item], track: OdometryTrack, notes: list[str] | None) -> Iterator[Item]:
    try:
        for item in items:
            yield track.attach(item)
    finally:
        close = getattr(items, "close", None)
        if callable(close):  # a stream stopped early (an error, Ctrl-C) stops its source too
            close()
    if track.frames_without and notes is not None:
        notes.append(f"source.topics.odometry: {track.frames_without} of "
                     f"{track.frames_with + track.frames_without} frames had no odometry pose (outside "
                     f"the topic's time span or in a hole over {MAX_GAP_S:g} s): no relative-pose factor "
                     "to or from their states")
