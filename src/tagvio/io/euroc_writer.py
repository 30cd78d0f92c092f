"""Write EuRoC/ASL dataset folders incrementally (the simulator's output, test fixtures).

Files follow :mod:`tagvio.io.euroc` exactly: ``sensor.yaml`` with the ``%YAML:1.0`` first line,
``data.csv`` files with EuRoC's headers, PNG images ``camN/data/<t_ns>.png``, ``tag_detections.csv``,
``state_groundtruth_estimate0/data.csv`` and the root ``tags.yaml``. Floats are written with the
shortest text that reads back to the same double and ``t_ns`` as integers, so
``EurocDataset.open(path)`` returns exactly what was written.
"""

from __future__ import annotations

import os
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import DatasetError
from tagvio.io.calibration import SensorRig, write_euroc_camera, write_euroc_imu
from tagvio.io.euroc_csv import (
    CAMERA_HEADER,
    GROUND_TRUTH_HEADER,
    IMU_HEADER,
    TAGS_HEADER,
    format_ground_truth_row,
    format_imu_row,
    format_tag_rows,
)
from tagvio.io.records import GroundTruth, GroundTruthState, ImuData, TagDetectionsMessage
from tagvio.io.tagmap import TAG_FAMILIES, TagMap, write_tag_map
from tagvio.io.yamlio import EUROC_YAML_HEADER, write_text_atomic

__all__ = ["EurocWriter"]

_GT_FOLDER = "state_groundtruth_estimate0"
_IDENTITY_SENSOR_YAML = (
    f"{EUROC_YAML_HEADER}\nsensor_type: visual-inertial\ncomment: ground truth of the body frame\n"
    "T_BS:\n  cols: 4\n  rows: 4\n  data: [1.0, 0.0, 0.0, 0.0,\n         0.0, 1.0, 0.0, 0.0,\n"
    "         0.0, 0.0, 1.0, 0.0,\n         0.0, 0.0, 0.0, 1.0]\n"
)


class EurocWriter:
    """Incremental writer of an EuRoC folder ``path/mav0`` (``path`` may also be the ``mav0`` folder).

    Use as a context manager (or call :meth:`close`). Times must increase strictly per sensor (tag
    messages: per camera); non-finite samples are rejected. An existing non-empty ``mav0`` is an error
    unless ``overwrite=True`` (files written again are replaced; others are left alone).
    Tag messages without detections add no rows (the format has one row per detection).
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> None:
        p = Path(path)
        self.root = p.parent if p.name == "mav0" else p
        self.mav0 = self.root / "mav0"
        if self.mav0.exists() and any(self.mav0.iterdir()) and not overwrite:
            raise DatasetError(f"{self.mav0}: already exists and is not empty; write into a new folder (for "
                               "tagvio simulate: another --out), or delete this one first")
        self.mav0.mkdir(parents=True, exist_ok=True)
        self._files: dict[str, IO[str]] = {}
        self._closed = False
        self._gt_columns = 0
        self._last: dict[str, int] = {}
        self.counts: dict[str, int] = {}

    # ----------------------------------------------------------------------------------- plumbing

    def _open(self, key: str, rel: str, header: str) -> IO[str]:
        if self._closed:
            raise DatasetError(f"{self.mav0}: the EurocWriter is closed; open a new one to write more")
        f = self._files.get(key)
        if f is None:
            path = self.mav0 / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            f = open(path, "w", encoding="utf-8", newline="\n")
            f.write(header + "\n")
            self._files[key] = f
        return f

    def _check_time(self, key: str, t_ns: int, what: str) -> int:
        t = int(t_ns)
        last = self._last.get(key)
        if last is not None and t <= last:
            raise DatasetError(f"{self.mav0}: {what} at t_ns={t} does not follow the previous one ({last}); "
                               "times must increase strictly per sensor")
        self._last[key] = t
        self.counts[key] = self.counts.get(key, 0) + 1
        return t

    @staticmethod
    def _camera_name(camera: str) -> str:
        if not (camera.startswith("cam") and camera[3:].isdigit()):
            raise DatasetError(f"camera name {camera!r} must be cam0, cam1, ... in an EuRoC folder")
        return camera

    # ------------------------------------------------------------------------------------ writers

    def write_rig(self, rig: SensorRig) -> None:
        """``imu0/sensor.yaml`` (if the rig has an IMU) and ``camN/sensor.yaml`` for every camera."""
        if rig.imu is not None:
            write_euroc_imu(self.mav0 / "imu0" / "sensor.yaml", rig.imu)
        for cam in rig.cameras:
            write_euroc_camera(self.mav0 / self._camera_name(cam.name) / "sensor.yaml", cam)

    def add_imu(self, t_ns: int, gyro: ArrayLike, accel: ArrayLike) -> None:
        """One IMU sample: gyro (rad/s) and accel (m/s^2), each (3,), in the IMU frame."""
        g = np.asarray(gyro, dtype=np.float64).reshape(3)
        a = np.asarray(accel, dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            raise DatasetError(f"{self.mav0}: IMU sample at t_ns={int(t_ns)} has NaN or infinite values")
        t = self._check_time("imu0", t_ns, "IMU sample")
        self._open("imu0", "imu0/data.csv", IMU_HEADER).write(format_imu_row(t, g, a) + "\n")

    def write_imu(self, imu: ImuData) -> None:
        """All samples of ``imu`` (appended after any written before), checked as :meth:`add_imu`."""
        n = len(imu)
        if n == 0:
            return
        t = np.asarray(imu.t_ns, dtype=np.int64)
        g = np.asarray(imu.gyro, dtype=np.float64).reshape(n, 3)
        a = np.asarray(imu.accel, dtype=np.float64).reshape(n, 3)
        bad = ~(np.all(np.isfinite(g), axis=1) & np.all(np.isfinite(a), axis=1))
        if bad.any():
            i = int(np.argmax(bad))
            raise DatasetError(f"{self.mav0}: IMU sample {i} (t_ns={int(t[i])}) has NaN or infinite values")
        last = self._last.get("imu0")
        steps = np.diff(t) if last is None else np.diff(np.concatenate([[last], t]))
        if np.any(steps <= 0):
            i = int(np.argmax(steps <= 0)) + (1 if last is None else 0)
            raise DatasetError(f"{self.mav0}: IMU sample {i} at t_ns={int(t[i])} does not follow the "
                               "previous one; times must increase strictly per sensor")
        f = self._open("imu0", "imu0/data.csv", IMU_HEADER)
        rows = zip(t.tolist(), g.tolist(), a.tolist())
        f.write("".join(format_imu_row(ti, gi, ai) + "\n" for ti, gi, ai in rows))
        self._last["imu0"] = int(t[-1])
        self.counts["imu0"] = self.counts.get("imu0", 0) + n

    def add_image(self, camera: str, t_ns: int, image: NDArray[np.generic]) -> None:
        """Write ``camN/data/<t_ns>.png`` (uint8 or uint16, (H, W) or (H, W, 3)) and list it in
        ``camN/data.csv``."""
        import cv2  # deferred: only image writing needs OpenCV

        cam = self._camera_name(camera)
        img = np.asarray(image)
        if img.dtype not in (np.uint8, np.uint16) or img.ndim not in (2, 3):
            raise DatasetError(f"{self.mav0}: image of {cam} at t_ns={int(t_ns)} must be uint8/uint16 "
                               f"(H, W) or (H, W, 3), got {img.dtype} {img.shape}")
        t = self._check_time(f"{cam}/images", t_ns, f"{cam} image")
        name = f"{t}.png"
        path = self.mav0 / cam / "data" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(path), img):
            raise DatasetError(f"{path}: OpenCV could not write the image")
        self._open(f"{cam}/images", f"{cam}/data.csv", CAMERA_HEADER).write(f"{t},{name}\n")

    def add_tag_detections(self, msg: TagDetectionsMessage) -> None:
        """Append the detections of one image to ``camN/tag_detections.csv``."""
        cam = self._camera_name(msg.camera)
        seen: set[tuple[str, int]] = set()
        for d in msg.detections:
            c = np.asarray(d.corners, dtype=np.float64)
            if c.shape != (4, 2) or not np.all(np.isfinite(c)):
                raise DatasetError(f"{self.mav0}: {cam} detection of {d.family} id {d.tag_id} at "
                                   f"t_ns={int(msg.t_ns)} must have finite (4, 2) corners")
            if d.family not in TAG_FAMILIES:
                raise DatasetError(f"{self.mav0}: unknown tag family {d.family!r}; use one of {TAG_FAMILIES}")
            if (d.family, d.tag_id) in seen:
                raise DatasetError(f"{self.mav0}: {cam} at t_ns={int(msg.t_ns)} detects {d.family} id "
                                   f"{d.tag_id} twice")
            seen.add((d.family, d.tag_id))
        self._check_time(f"{cam}/tags", msg.t_ns, f"{cam} tag detections")
        f = self._open(f"{cam}/tags", f"{cam}/tag_detections.csv", TAGS_HEADER)
        for row in format_tag_rows(msg):
            f.write(row + "\n")

    def add_ground_truth(self, s: GroundTruthState) -> None:
        """One ground-truth state of T_w_b (p, q, v, biases).

        The first state fixes the columns: all 17 when v and biases are finite, 8 (t, p, q) when they
        are NaN (a pose-only reference such as Vicon), 4 (t, p) when q is NaN too.
        """
        fields = (s.p_w_b, s.q_w_b_xyzw, s.v_w_b, s.b_gyro, s.b_accel)
        vals = [np.asarray(a, dtype=np.float64) for a in fields]
        finite = [bool(np.all(np.isfinite(a))) for a in vals]
        cols = 17 if all(finite) else 8 if all(finite[:2]) else 4 if finite[0] else 0
        if cols == 0 or (self._gt_columns and cols < self._gt_columns) or (
                cols == 4 and not all(np.isnan(a).all() for a in vals[1:])) or (
                cols == 8 and not all(np.isnan(a).all() for a in vals[2:])):
            raise DatasetError(f"{self.mav0}: ground-truth state at t_ns={int(s.t_ns)} has NaN or infinite "
                               "values where the earlier states (or its own other fields) are finite")
        t = self._check_time("gt", s.t_ns, "ground-truth state")
        if not self._gt_columns:
            self._gt_columns = cols
            write_text_atomic(self.mav0 / _GT_FOLDER / "sensor.yaml", _IDENTITY_SENSOR_YAML)
        header = ", ".join(GROUND_TRUTH_HEADER.split(", ")[: self._gt_columns])
        f = self._open("gt", f"{_GT_FOLDER}/data.csv", header)
        row = format_ground_truth_row(t, *vals).split(",")[: self._gt_columns]
        f.write(",".join(row) + "\n")

    def write_ground_truth(self, gt: GroundTruth) -> None:
        """All states of ``gt`` to ``state_groundtruth_estimate0/data.csv``."""
        for s in gt.states():
            self.add_ground_truth(s)

    def write_tag_map(self, tag_map: TagMap) -> None:
        """The root ``tags.yaml`` (next to ``mav0``)."""
        write_tag_map(self.root / "tags.yaml", tag_map)

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()
        self._closed = True

    def __enter__(self) -> EurocWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
