"""tagvio.estimator: the moving horizon estimator (IMU + tag corners + static parameters) and the
full batch. See ``docs/estimator.md``."""

from tagvio.estimator.batch import BatchResult, run_full_batch
from tagvio.estimator.config import EstimatorConfig
from tagvio.estimator.measurements import BuiltFactor, MeasurementModel, TagMeasurementModel
from tagvio.estimator.mhe import MovingHorizonEstimator
from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult, TagKey

__all__ = [
    "BatchResult",
    "BuiltFactor",
    "EstimatorConfig",
    "FrameMeasurements",
    "MeasurementModel",
    "MovingHorizonEstimator",
    "State",
    "StaticParameters",
    "StepResult",
    "TagKey",
    "TagMeasurementModel",
    "run_full_batch",
]
