"""Camera models: pinhole with radial-tangential (radtan) or equidistant (equi) distortion.

CONTRACT (filled in by the geometry work): the dataclass fields below are fixed; the methods are
vectorized over (N, 3) points / (N, 2) pixels. Pixels follow the OpenCV convention (centre of the
top-left pixel is (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

Distortion = Literal["none", "radtan", "equidistant"]


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics with optional distortion.

    ``dist_coeffs``: radtan ``(k1, k2, p1, p2)`` or ``(k1, k2, p1, p2, k3)`` (OpenCV order);
    equidistant ``(k1, k2, k3, k4)`` (Kalibr ``equi`` / OpenCV fisheye); none ``()``.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: Distortion = "none"
    dist_coeffs: tuple[float, ...] = ()

    @property
    def K(self) -> NDArray[np.float64]:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
