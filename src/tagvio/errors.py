"""The one exception hierarchy of tagvio.

Every error the library raises on purpose derives from :class:`TagvioError`. Messages name the
file, line, field or topic at fault and say what to do about it.
"""

from __future__ import annotations

__all__ = [
    "BagError",
    "CalibrationError",
    "ConfigError",
    "DatasetError",
    "EstimatorError",
    "EvaluationError",
    "GeometryError",
    "ImuCalibrationError",
    "InitializationError",
    "ScenarioError",
    "TagMapError",
    "TagvioError",
    "TrajectoryError",
]


class TagvioError(Exception):
    """Root of every error tagvio raises on purpose."""


class GeometryError(TagvioError):
    """Invalid geometric input: non-finite values, degenerate configurations, bad shapes."""


class DatasetError(TagvioError):
    """A dataset folder, CSV file or measurement stream is missing, malformed or inconsistent."""


class BagError(DatasetError):
    """A ROS 1 or ROS 2 bag cannot be read: missing topic, unknown type, truncated file."""


class CalibrationError(TagvioError):
    """A calibration file (sensor.yaml, camchain.yaml, imu.yaml, tags.yaml) is missing or invalid."""


class ImuCalibrationError(CalibrationError):
    """An IMU calibration file (EuRoC imu0/sensor.yaml, Kalibr imu.yaml) is missing or invalid."""


class TagMapError(CalibrationError):
    """A tag map file (``tags.yaml``) is missing or invalid."""


class TrajectoryError(TagvioError):
    """A trajectory file or array is malformed (TUM, EuRoC, KITTI)."""


class ConfigError(TagvioError):
    """A run or scenario configuration has unknown keys or invalid values."""


class ScenarioError(ConfigError):
    """A simulator scenario cannot be simulated as described."""


class EvaluationError(TagvioError):
    """Trajectories cannot be compared: no overlap, too few poses, NaN poses."""


class EstimatorError(TagvioError):
    """The estimator cannot proceed with the given measurements or configuration."""


class InitializationError(EstimatorError):
    """The estimator cannot start yet; the message says what it waits for."""
