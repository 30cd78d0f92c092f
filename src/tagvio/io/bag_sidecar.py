"""The side-car folder of a bag, ``<bag>.calibration/``: calibration and tag map that bags do not carry.

It holds a Kalibr ``camchain.yaml`` (T_cam_imu, intrinsics, ``rostopic`` per camera) and ``imu.yaml``, a
``tags.yaml`` tag map, and tagvio's ``topics.yaml`` (the :class:`BagTopics` a :class:`BagWriter` used).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tagvio.io.bag_topics import BagTopics, TopicInfo
from tagvio.io.calibration import SensorRig
from tagvio.io.tagmap import TagMap

__all__ = ["calibration_dir", "kalibr_topics", "load_rig", "load_tag_map", "rig_files"]


def calibration_dir(bag: str | Path) -> Path:
    """The side-car folder of a bag: ``<bag>.calibration`` next to the bag file or folder."""
    p = Path(bag)
    return p.with_name(p.name.rstrip("/") + ".calibration")


def rig_files(rig: str | Path | None, side: Path) -> tuple[Path, Path] | None:
    """(camchain.yaml, imu.yaml) to read: from ``rig`` (a camchain file or a folder) or the side-car."""
    if rig is not None:
        p = Path(rig)
        if not p.is_dir():
            return p, p.with_name("imu.yaml")
        side = p
    camchain = side / "camchain.yaml"
    return (camchain, side / "imu.yaml") if camchain.is_file() else None


def load_rig(files: tuple[Path, Path] | None) -> SensorRig | None:
    if files is None:
        return None
    from tagvio.io.kalibr import read_kalibr_camchain, read_kalibr_imu

    camchain, imu_path = files
    return SensorRig(read_kalibr_imu(imu_path) if imu_path.is_file() else None,
                     tuple(read_kalibr_camchain(camchain)))


def kalibr_topics(files: tuple[Path, Path] | None, infos: list[TopicInfo]) -> BagTopics | None:
    """Topics named by Kalibr's ``rostopic`` keys (camchain: per camera; imu.yaml), when every one of
    them is in the bag (a calibration made on another bag may name other topics: then None)."""
    if files is None:
        return None
    from tagvio.errors import TagvioError
    from tagvio.io.yamlio import load_yaml

    names = {t.name for t in infos}
    images: dict[str, str] = {}
    imu: str | None = None
    try:
        chain = load_yaml(files[0])
        if isinstance(chain, dict):
            images = {str(k): str(v["rostopic"]) for k, v in chain.items()
                      if isinstance(v, dict) and v.get("rostopic")}
        if files[1].is_file():
            d = load_yaml(files[1])
            if isinstance(d, dict):
                node: dict[str, Any] = d["imu0"] if isinstance(d.get("imu0"), dict) else d
                imu = str(node["rostopic"]) if node.get("rostopic") else None
    except TagvioError:
        return None  # the calibration readers report what is wrong with the files
    if not images or any(t not in names for t in images.values()) or (imu is not None and imu not in names):
        return None
    return BagTopics(imu=imu, images=images)


def load_tag_map(tag_map: TagMap | str | Path | None, side: Path) -> TagMap | None:
    if isinstance(tag_map, TagMap):
        return tag_map
    from tagvio.io import tagmap as tm

    p = Path(tag_map) if tag_map is not None else side / "tags.yaml"
    if tag_map is None and not p.is_file():
        return None
    return tm.read_tag_map(p)
