"""Scenario description as frozen dataclasses (pure data; parsed from YAML by ``scenario.py``).

Frames: world ``w`` gravity-aligned, z up; all lengths in metres, rates in Hz, times in seconds
relative to the recording start except ``start_time_ns``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from tagvio.geometry.camera import PinholeCamera
from tagvio.sim.imu import ImuErrorModel
from tagvio.sim.motion import SmoothSignal

FloatArray = NDArray[np.float64]

__all__ = [
    "BoxSpec",
    "CameraSpec",
    "DetectionSpec",
    "GridSpec",
    "ImuSpec",
    "RenderSpec",
    "RoomSpec",
    "Scenario",
    "TagPlacement",
    "TrajectorySpec",
    "WorldSpec",
]


@dataclass(frozen=True)
class TrajectorySpec:
    """Body position signals (m) and view angles (rad) plus the standing-still start."""

    x: SmoothSignal
    y: SmoothSignal
    z: SmoothSignal
    yaw: SmoothSignal
    pitch: SmoothSignal
    roll: SmoothSignal
    static_s: float = 0.0  # standing still for this long at the start
    ramp_s: float = 1.0  # then the motion fades in over this long


@dataclass(frozen=True)
class RoomSpec:
    """An axis-aligned room: floor, ceiling and four walls facing inwards."""

    origin: tuple[float, float, float] = (-4.0, -3.0, 0.0)  # the corner with the smallest x, y, z
    size: tuple[float, float, float] = (8.0, 6.0, 3.0)
    ceiling: bool = True


@dataclass(frozen=True)
class BoxSpec:
    """A box standing in the room (top and four sides, outward), rotated by ``yaw`` about z."""

    name: str
    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_rad: float = 0.0


@dataclass(frozen=True)
class TagPlacement:
    """One tag on a plane: centre at plane coordinates ``center`` (m), rotated in the plane."""

    family: str
    tag_id: int
    size: float  # black square edge (m)
    plane: str
    center: tuple[float, float]
    angle_rad: float = 0.0


@dataclass(frozen=True)
class GridSpec:
    """An AprilGrid (Kalibr layout): ids row by row from the bottom-left tag, whose centre is ``corner``."""

    family: str
    rows: int
    cols: int
    size: float
    spacing: float  # gap between tags as a fraction of ``size`` (Kalibr's tagSpacing)
    plane: str
    corner: tuple[float, float]
    first_id: int = 0

    def placements(self) -> tuple[TagPlacement, ...]:
        pitch = self.size * (1.0 + self.spacing)
        return tuple(
            TagPlacement(
                self.family,
                self.first_id + r * self.cols + c,
                self.size,
                self.plane,
                (self.corner[0] + c * pitch, self.corner[1] + r * pitch),
            )
            for r in range(self.rows)
            for c in range(self.cols)
        )


@dataclass(frozen=True)
class WorldSpec:
    """The static scene. ``tag_map_frame``: ``world`` or the name of a plane whose frame is the map."""

    seed: int = 0
    texel_size: float = 0.004  # m per texel of the procedural textures
    room: RoomSpec | None = field(default_factory=RoomSpec)
    boxes: tuple[BoxSpec, ...] = ()
    tags: tuple[TagPlacement, ...] = ()
    grids: tuple[GridSpec, ...] = ()
    tag_map_frame: str = "world"

    def all_tags(self) -> tuple[TagPlacement, ...]:
        out = list(self.tags)
        for g in self.grids:
            out.extend(g.placements())
        return tuple(out)


@dataclass(frozen=True)
class ImuSpec:
    rate_hz: float = 200.0
    errors: ImuErrorModel = field(default_factory=ImuErrorModel)


@dataclass(frozen=True)
class CameraSpec:
    """One camera. ``time_offset_s``: the true camera-IMU clock offset in Kalibr's convention
    (``t_imu = t_cam + offset``): an image stamped ``t_cam`` shows the scene at IMU time
    ``t_cam + offset``. The written calibration does not know it (``timeshift_cam_imu`` 0)."""

    name: str
    camera: PinholeCamera
    T_b_c: FloatArray  # (4, 4)
    rate_hz: float = 20.0
    time_offset_s: float = 0.0


@dataclass(frozen=True)
class RenderSpec:
    """Image formation: gray levels 0..255 after exposure gain, blur and noise."""

    noise_sigma: float = 1.5  # gray levels, Gaussian
    psf_sigma_px: float = 0.5  # optical blur (Gaussian PSF); 0 = none
    exposure_time_s: float = 0.004  # shutter open time (motion blur spans it)
    blur_samples: int = 1  # sub-frame renders averaged for motion blur; 1 = none
    gain: float = 1.0  # mean exposure gain
    gain_amplitude: float = 0.0  # relative exposure change: gain * (1 + A sin(2 pi f t))
    gain_frequency_hz: float = 0.1
    vignetting: float = 0.15  # relative darkening at the image corners


@dataclass(frozen=True)
class DetectionSpec:
    """Tag detections made from the true projections (``tag_detections.csv``)."""

    enabled: bool = True
    pixel_sigma: float = 0.3  # px, Gaussian on each corner coordinate
    min_size_px: float = 12.0  # shortest tag edge in the image
    margin_px: float = 2.0  # corners at least this far inside the image
    max_angle_deg: float = 80.0  # angle between the tag normal and the line of sight


@dataclass(frozen=True)
class Scenario:
    """A complete simulation description; ``source`` names the YAML file it came from."""

    name: str
    description: str
    duration_s: float
    trajectory: TrajectorySpec
    world: WorldSpec
    imu: ImuSpec
    cameras: tuple[CameraSpec, ...]
    render: RenderSpec = field(default_factory=RenderSpec)
    detections: DetectionSpec = field(default_factory=DetectionSpec)
    start_time_ns: int = 1_000_000_000_000
    gravity: float = 9.81
    source: str = "<memory>"
