"""tagvio: visual-inertial state estimation with AprilTags, as a moving horizon estimator."""

from tagvio.errors import TagvioError

__version__ = "0.1.0"

__all__ = ["TagvioError", "__version__"]
