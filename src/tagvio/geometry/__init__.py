"""tagvio.geometry: SO(3)/SE(3) math (:mod:`.lie`), camera models (:mod:`.camera`) and
triangulation (:mod:`.triangulation`).

The gtsam adapter (:mod:`tagvio.geometry.gtsam_adapter`) is imported explicitly by those who need
gtsam, so that importing the geometry does not load gtsam.
"""

from tagvio.geometry.camera import PinholeCamera, distortion_from_name
from tagvio.geometry.triangulation import (
    Triangulation,
    TriangulationBatch,
    triangulate_point,
    triangulate_points,
)

__all__ = [
    "PinholeCamera",
    "Triangulation",
    "TriangulationBatch",
    "distortion_from_name",
    "triangulate_point",
    "triangulate_points",
]
