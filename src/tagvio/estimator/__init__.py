"""tagvio.estimator: the moving horizon estimator (IMU + tag corners + static parameters) and the
full batch. See ``docs/estimator.md``."""

from typing import TYPE_CHECKING

from tagvio._lazy import lazy_exports

if TYPE_CHECKING:  # the names for type checkers; at run time each is imported on first use
    from tagvio.estimator.batch import BatchResult, run_full_batch
    from tagvio.estimator.config import EstimatorConfig
    from tagvio.estimator.measurements import BuiltFactor, MeasurementModel, TagMeasurementModel
    from tagvio.estimator.mhe import MovingHorizonEstimator
    from tagvio.estimator.types import FrameMeasurements, State, StaticParameters, StepResult, TagKey

_EXPORTS = {
    "BatchResult": "batch",
    "run_full_batch": "batch",
    "EstimatorConfig": "config",
    "BuiltFactor": "measurements",
    "MeasurementModel": "measurements",
    "TagMeasurementModel": "measurements",
    "MovingHorizonEstimator": "mhe",
    "FrameMeasurements": "types",
    "State": "types",
    "StaticParameters": "types",
    "StepResult": "types",
    "TagKey": "types",
}

__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)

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
