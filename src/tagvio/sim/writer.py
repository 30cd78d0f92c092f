"""``simulate``: generate a scenario and write it as a dataset (EuRoC folder or ROS bag) with the io writers.

Besides what the writers store (calibration ``sensor.yaml``/camchain, ``tags.yaml``, IMU, images,
``tag_detections.csv``, ground truth), two files carry the rest of the truth, next to ``tags.yaml``
(the dataset root, or the bag's ``<bag>.calibration/`` side-car folder):

- ``sim_truth.yaml``: scenario name and source, seed, duration, gravity, ``T_w_m`` (the tag map frame
  in the world), ``T_b_c`` and the true camera-IMU ``time_offset_s`` (t_imu = t_cam + offset) per
  camera, the initial biases;
- ``landmarks.csv``: ``#x [m],y [m],z [m]`` texture corner points in the world frame.

Everything is written in time order (IMU and ground truth up to a frame, then its tag detections and
images), which bag readers prefer.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml

from tagvio.errors import ScenarioError
from tagvio.io.bag_reader import calibration_dir
from tagvio.io.bag_writer import BagWriter
from tagvio.io.euroc_writer import EurocWriter
from tagvio.io.records import GroundTruth, ImuData, TagDetectionsMessage
from tagvio.sim.recording import Recording, generate
from tagvio.sim.spec import Scenario

__all__ = ["Format", "simulate", "write_recording"]

Format = Literal["euroc", "rosbag1", "rosbag2"]
Progress = Callable[[int, int], None]


def _slice_imu(imu: ImuData, a: int, b: int) -> ImuData:
    return ImuData(imu.t_ns[a:b], imu.gyro[a:b], imu.accel[a:b])


def _slice_gt(gt: GroundTruth, a: int, b: int) -> GroundTruth:
    return GroundTruth(
        gt.t_ns[a:b], gt.p_w_b[a:b], gt.q_w_b_xyzw[a:b], gt.v_w_b[a:b], gt.b_gyro[a:b], gt.b_accel[a:b]
    )


def _truth_files(rec: Recording, folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    gt = rec.ground_truth
    doc: dict[str, Any] = {
        "scenario": rec.scenario.name,
        "scenario_source": rec.scenario.source,
        "seed": rec.seed,
        "duration_s": rec.duration_s,
        "start_time_ns": rec.scenario.start_time_ns,
        "gravity_w": [0.0, 0.0, -rec.scenario.gravity],
        "T_w_m": rec.T_w_m.tolist(),
        "T_b_c": {c.name: c.T_b_c.tolist() for c in rec.rig.cameras},
        "time_offset_s": {c.name: c.time_offset_s for c in rec.scenario.cameras},
        "initial_gyro_bias": gt.b_gyro[0].tolist(),
        "initial_accel_bias": gt.b_accel[0].tolist(),
        "landmarks": "landmarks.csv",
    }
    (folder / "sim_truth.yaml").write_text(
        "# tagvio simulator: true static parameters (frames: see CONVENTIONS)\n"
        + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None)
    )
    lines = ["#x [m],y [m],z [m]"] + [f"{x!r},{y!r},{z!r}" for x, y, z in rec.landmarks_w.tolist()]
    (folder / "landmarks.csv").write_text("\n".join(lines) + "\n")


def write_recording(
    rec: Recording,
    out: str | Path,
    fmt: Format = "euroc",
    *,
    render: bool = True,
    detections: bool = True,
    progress: Progress | None = None,
) -> Path:
    """Write a generated recording; returns the dataset path (folder, ``.bag`` file or ROS 2 folder).

    ``render=False`` writes no images (IMU, ground truth and tag detections only).
    """
    path = Path(out)
    writer: EurocWriter | BagWriter
    if fmt == "euroc":
        writer = EurocWriter(path)
        side = writer.root
    elif fmt in ("rosbag1", "rosbag2"):
        if fmt == "rosbag1" and path.suffix != ".bag":
            path = path.with_suffix(".bag") if path.suffix == "" else path
        path.parent.mkdir(parents=True, exist_ok=True)
        writer = BagWriter(path, fmt)
        side = calibration_dir(path)
    else:
        raise ScenarioError(f"unknown output format {fmt!r}; use 'euroc', 'rosbag1' or 'rosbag2'")
    cams = [c.name for c in rec.rig.cameras]
    events = sorted({int(t) for c in cams for t in rec.frame_times_ns[c]})
    det_by_time = {c: {m.t_ns: m for m in rec.tag_detections[c]} for c in cams}
    frames_of = {c: set(rec.frame_times_ns[c].tolist()) for c in cams}
    total = sum(len(rec.frame_times_ns[c]) for c in cams)
    done = 0
    with writer:
        writer.write_rig(rec.rig)
        writer.write_tag_map(rec.tag_map)
        t_imu = rec.imu.t_ns
        start = 0
        for t in [*events, None]:
            stop = len(t_imu) if t is None else int(np.searchsorted(t_imu, t, side="right"))
            if stop > start:
                writer.write_imu(_slice_imu(rec.imu, start, stop))
                writer.write_ground_truth(_slice_gt(rec.ground_truth, start, stop))
                start = stop
            if t is None:
                break
            for c in cams:
                if t not in frames_of[c]:
                    continue
                if detections:
                    msg: TagDetectionsMessage = det_by_time[c][t]
                    writer.add_tag_detections(msg)
                if render:
                    writer.add_image(c, t, rec.render(c, t))
                done += 1
                if progress is not None:
                    progress(done, total)
    _truth_files(rec, side)
    return path


def simulate(
    scenario: Scenario,
    out: str | Path,
    fmt: Format = "euroc",
    seed: int = 0,
    duration_s: float | None = None,
    render: bool = True,
    detections: bool = True,
    progress: Progress | None = None,
) -> Path:
    """Generate ``scenario`` and write it to ``out`` in ``fmt``; returns the written path."""
    if fmt not in ("euroc", "rosbag1", "rosbag2"):
        raise ScenarioError(f"unknown output format {fmt!r}; use 'euroc', 'rosbag1' or 'rosbag2'")
    rec = generate(scenario, seed=seed, duration_s=duration_s)
    return write_recording(
        rec, out, fmt, render=render, detections=detections and scenario.detections.enabled, progress=progress
    )
