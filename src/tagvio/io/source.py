"""One entry point for recordings: :func:`open_source` returns a :class:`Source` for an EuRoC/ASL
folder (:class:`tagvio.io.euroc.EurocDataset`) or a ROS 1 / ROS 2 bag (:class:`tagvio.io.bag.BagSource`).

Accepted paths:

* an EuRoC/ASL dataset folder: one holding ``mav0/``, or the ``mav0`` folder itself (``imu0/``,
  ``cam0/``, ... inside), as :func:`tagvio.io.euroc.find_mav0` recognizes it;
* a ROS 1 bag (``*.bag``), a ROS 2 bag folder (``metadata.yaml`` inside), or a bare ROS 2 storage
  file (``*.db3``, ``*.mcap``).
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from tagvio.errors import DatasetError
from tagvio.io.calibration import SensorRig
from tagvio.io.records import GroundTruth, ImuData, Record
from tagvio.io.tagmap import TagMap

__all__ = ["Source", "open_source", "source_kind"]


@runtime_checkable
class Source(Protocol):
    """What every recording offers the pipeline (times in integer ns, frames per the conventions)."""

    @property
    def path(self) -> Path: ...

    @property
    def rig(self) -> SensorRig | None: ...

    @property
    def tag_map(self) -> TagMap | None: ...

    @property
    def camera_names(self) -> tuple[str, ...]: ...

    def stream(self, cameras: Sequence[str] | None = None, images: bool = True, tags: bool = True,
               ground_truth: bool = False) -> Iterator[Record]:
        """All records, time ordered; at equal t_ns: IMU, then tag detections, then images."""
        ...

    def imu(self) -> ImuData: ...

    def ground_truth(self) -> GroundTruth | None: ...


def source_kind(path: str | Path) -> str | None:
    """``"euroc"``, ``"rosbag1"``, ``"rosbag2"``, ``"db3"``, ``"mcap"``, or None for anything else."""
    from tagvio.io.bag_topics import bag_kind

    p = Path(path)
    kind = bag_kind(p)
    if kind is not None:
        return kind
    if p.is_dir():
        from tagvio.io.euroc import find_mav0

        try:
            find_mav0(p)
        except DatasetError:
            return None
        return "euroc"
    return None


_ACCEPTED = ("an EuRoC/ASL folder (holding mav0/, or mav0 itself), a ROS 1 .bag file, a ROS 2 bag folder "
             "with metadata.yaml, or a .db3/.mcap file")


def _call(factory: Callable[..., Any], what: str, path: Path, options: dict[str, Any]) -> Any:
    try:
        inspect.signature(factory).bind(path, **options)
    except TypeError as exc:
        raise DatasetError(f"{path}: option(s) {sorted(options)} not accepted for {what}: {exc}") from None
    return factory(path, **options)


def open_source(path: str | Path, **options: Any) -> Source:
    """Open a recording; ``options`` go to ``EurocDataset.open`` or :class:`BagSource` (``topics``,
    ``rig``, ``tag_map``, ``time_source``, ``tag_pixel_offset``, ``reorder_window_s``, ``on_disorder``).
    """
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: no such file or folder; expected {_ACCEPTED}")
    kind = source_kind(p)
    if kind == "euroc":
        from tagvio.io.euroc import EurocDataset

        src: Source = _call(EurocDataset.open, "an EuRoC folder", p, options)
        return src
    if kind is not None:
        from tagvio.io.bag_reader import BagSource

        bag: Source = _call(BagSource, "a bag", p, options)
        return bag
    raise DatasetError(f"{p}: not a recording tagvio reads; expected {_ACCEPTED}")


if TYPE_CHECKING:  # mypy proves that both readers are Sources
    from tagvio.io.bag_reader import BagSource
    from tagvio.io.euroc import EurocDataset

    def _conforms(bag: BagSource, euroc: EurocDataset) -> tuple[Source, Source]:
        return bag, euroc
