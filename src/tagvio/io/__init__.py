"""tagvio.io: measurement records and the readers and writers of every file format tagvio uses.

- :mod:`~tagvio.io.records`: IMU samples, images, tag detections, ground-truth states.
- :mod:`~tagvio.io.euroc`: EuRoC/ASL dataset folders (:class:`EurocDataset`, :class:`EurocWriter`).
- :mod:`~tagvio.io.calibration` / :mod:`~tagvio.io.kalibr`: EuRoC ``sensor.yaml`` and Kalibr
  ``camchain.yaml`` / ``imu.yaml``.
- :mod:`~tagvio.io.tagmap`: ``tags.yaml`` tag maps.
- :mod:`~tagvio.io.imu_checks`: :class:`ImuLimits`, the physically possible IMU samples.
- :mod:`~tagvio.io.trajectory`: TUM, EuRoC and KITTI trajectories.
- :mod:`~tagvio.io.bag` and :mod:`~tagvio.io.source`: ROS bags and the common ``open_source``
  (imported from their modules; they pull in rosbags).

File formats are described for users in ``docs/formats.md``.
"""

from tagvio.io.calibration import (
    CameraCalibration,
    ImuCalibration,
    SensorRig,
    read_euroc_camera,
    read_euroc_imu,
    write_euroc_camera,
    write_euroc_imu,
)
from tagvio.io.csvio import OrderReport
from tagvio.io.euroc import EurocDataset, EurocWriter
from tagvio.io.imu_checks import ImuLimits
from tagvio.io.kalibr import read_kalibr_camchain, read_kalibr_imu, write_kalibr_camchain, write_kalibr_imu
from tagvio.io.records import (
    GroundTruth,
    GroundTruthState,
    ImageMessage,
    ImuData,
    ImuSample,
    Record,
    TagDetection,
    TagDetectionsMessage,
)
from tagvio.io.tagmap import TagMap, TagSpec, read_tag_map, tag_corners, write_tag_map
from tagvio.io.trajectory import Trajectory, TrajectoryWriter, read_trajectory, write_trajectory
from tagvio.io.yamlio import load_yaml

__all__ = [
    "CameraCalibration",
    "EurocDataset",
    "EurocWriter",
    "GroundTruth",
    "GroundTruthState",
    "ImageMessage",
    "ImuCalibration",
    "ImuData",
    "ImuLimits",
    "ImuSample",
    "OrderReport",
    "Record",
    "SensorRig",
    "TagDetection",
    "TagDetectionsMessage",
    "TagMap",
    "TagSpec",
    "Trajectory",
    "TrajectoryWriter",
    "load_yaml",
    "read_euroc_camera",
    "read_euroc_imu",
    "read_kalibr_camchain",
    "read_kalibr_imu",
    "read_tag_map",
    "read_trajectory",
    "tag_corners",
    "write_euroc_camera",
    "write_euroc_imu",
    "write_kalibr_camchain",
    "write_kalibr_imu",
    "write_tag_map",
    "write_trajectory",
]
