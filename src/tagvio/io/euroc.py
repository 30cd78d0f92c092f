"""EuRoC/ASL dataset folders: :class:`EurocDataset` reads them, :class:`EurocWriter` writes them.

Layout (docs/formats.md, CONVENTIONS.md)::

    ROOT/tags.yaml                                  optional tag map (T_m_t)
    ROOT/mav0/imu0/{data.csv, sensor.yaml}          IMU (rad/s, m/s^2 in the IMU frame), T_BS = T_b_s
    ROOT/mav0/camN/{data.csv, data/<t_ns>.png, sensor.yaml, tag_detections.csv}
    ROOT/mav0/state_groundtruth_estimate0/data.csv  ground truth T_w_b, v, biases (or gt0, vicon0, leica0)

Everything but the images is read and checked when the dataset is opened, so errors surface at once,
naming the file and line; images are decoded lazily (``ImageMessage.image()``) as grayscale uint8.
Images listed in ``data.csv`` but absent on disk are reported in :attr:`EurocDataset.missing_images`
and skipped. Timestamps are the files' (camera clocks are not shifted by ``timeshift_ns``).
"""

from __future__ import annotations

import heapq
import os
import re
from collections.abc import Callable, Iterator, Sequence
from functools import partial
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, DatasetError
from tagvio.io.calibration import (
    CameraCalibration,
    ImuCalibration,
    SensorRig,
    read_euroc_camera,
    read_euroc_imu,
)
from tagvio.io.csvio import OrderReport
from tagvio.io.euroc_csv import (
    ImageList,
    TagTable,
    read_ground_truth_csv,
    read_ground_truth_csv_lenient,
    read_image_list,
    read_imu_csv,
    read_tag_detections_csv,
)
from tagvio.io.imu_checks import ImuLimits
from tagvio.io.records import (
    GroundTruth,
    GroundTruthState,
    ImageMessage,
    ImuData,
    ImuSample,
    Record,
    TagDetectionsMessage,
)
from tagvio.io.tagmap import TagMap, read_tag_map
from tagvio.io.yamlio import field_matrix4, load_yaml_mapping

__all__ = ["GROUND_TRUTH_FOLDERS", "IMU_TAIL_S", "EurocDataset", "EurocWriter", "find_mav0", "read_image"]

#: Ground-truth folders, in order of preference: full states first, then Vicon poses, Leica positions.
GROUND_TRUTH_FOLDERS = ("state_groundtruth_estimate0", "gt0", "vicon0", "leica0")
IMU_TAIL_S = 1.0  # IMU streamed beyond the last camera record (EurocDataset.stream)
_CAMERA_DIR = re.compile(r"cam(\d+)")


def find_mav0(path: str | os.PathLike[str]) -> Path:
    """The ``mav0`` folder of a dataset given either the folder that contains it or ``mav0`` itself."""
    p = Path(path)
    if not p.exists():
        raise DatasetError(f"{p}: folder not found; give the folder that contains mav0/ (or mav0 itself)")
    if not p.is_dir():
        raise DatasetError(f"{p}: is a file; give the EuRoC dataset folder that contains mav0/")
    if (p / "mav0").is_dir():
        return p / "mav0"
    if p.name == "mav0" or (p / "imu0").is_dir() or any(_CAMERA_DIR.fullmatch(c.name) for c in p.iterdir()):
        return p
    raise DatasetError(f"{p}: no mav0/ folder (nor imu0/ or camN/ inside); expected the EuRoC/ASL layout "
                       "ROOT/mav0/imu0/data.csv, ROOT/mav0/cam0/data.csv, ... (see docs/formats.md)")


def read_image(path: str, expected_shape: tuple[int, int] | None = None) -> NDArray[np.uint8]:
    """Decode an image file as grayscale uint8 (H, W); errors name the file."""
    import cv2  # deferred: only image readers need OpenCV

    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        what = "missing" if not os.path.exists(path) else "not a readable image (corrupt or unknown format)"
        raise DatasetError(f"{path}: {what}; replace the file or remove its line from data.csv")
    if expected_shape is not None and img.shape != expected_shape:
        raise DatasetError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but the camera's calibration "
                           f"says {expected_shape[1]}x{expected_shape[0]}; frame skipped")
    return np.asarray(img, dtype=np.uint8)


class EurocDataset:
    """A dataset folder in the EuRoC/ASL layout, checked when opened; see :meth:`open`.

    Attributes: ``root`` (the folder holding ``mav0``), ``mav0``, ``rig`` (:class:`SensorRig`; its
    ``imu`` is None without ``imu0/sensor.yaml``), ``camera_names``, ``tag_map`` (root ``tags.yaml``
    or None), ``missing_images`` (camera -> names listed in ``data.csv`` but absent, skipped),
    ``order_reports`` (file -> :class:`OrderReport`, one per CSV read), ``ground_truth_source`` (folder
    name or None), ``ground_truth_kind`` (``"full"``, ``"pose"``, ``"position"`` or None),
    ``warnings`` (human-readable notes on what was missing or repaired), ``skips`` (reason -> samples
    or rows dropped while reading: ``imu_samples_invalid``, ``ground_truth_rows_invalid``).
    """

    def __init__(self, root: Path, mav0: Path, rig: SensorRig, camera_names: tuple[str, ...],
                 tag_map: TagMap | None, imu: ImuData | None, images: dict[str, ImageList],
                 tags: dict[str, TagTable], ground_truth: GroundTruth | None, gt_source: str | None,
                 gt_kind: str | None, missing: dict[str, tuple[str, ...]], reports: dict[str, OrderReport],
                 warnings: list[str], skips: dict[str, int] | None = None) -> None:
        self.root = root
        self.mav0 = mav0
        self.path = root
        self.rig = rig
        self.camera_names = camera_names
        self.tag_map = tag_map
        self._imu = imu
        self._images = images
        self._tags = tags
        self._gt = ground_truth
        self.ground_truth_source = gt_source
        self.ground_truth_kind = gt_kind
        self.missing_images = missing
        self.order_reports = reports
        self.warnings = warnings
        self.skips: dict[str, int] = dict(skips or {})  # dropped while reading, by reason (summary.json)

    # ------------------------------------------------------------------------------------ opening

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, on_disorder: str = "error", rig: SensorRig | None = None,
             ground_truth: str = "auto", tag_map: str | os.PathLike[str] | TagMap | None = None,
             imu_limits: ImuLimits | None = None, imu_calibration: ImuCalibration | None = None,
             cameras: Sequence[str] | None = None) -> EurocDataset:
        """Open and check a dataset folder (the folder containing ``mav0``, or ``mav0`` itself).

        ``on_disorder``: duplicated or out-of-order timestamps in any CSV are an error by default
        (``"error"``, the message names the line); ``"sort"`` sorts them (keeping the first of equal
        times) and ``"drop"`` drops samples that go back in time; what was done is in
        :attr:`order_reports` and :attr:`warnings`. ``rig`` replaces the ``sensor.yaml`` calibration.
        ``ground_truth``: ``"auto"`` (the first of :data:`GROUND_TRUTH_FOLDERS` present), a folder
        name, or ``"none"``; with ``"auto"`` ground truth is optional: a file that cannot be read is a
        warning (the dataset opens without ground truth) and rows with NaN or infinite values are
        skipped and counted (:attr:`skips` ``ground_truth_rows_invalid``). ``tag_map``: a ``tags.yaml``
        path or a :class:`TagMap` instead of the root ``tags.yaml``. ``imu_limits``: IMU samples that
        are non-finite or beyond the limits are an error naming the line, or dropped and counted
        (:attr:`skips` ``imu_samples_invalid``) (:class:`~tagvio.io.imu_checks.ImuLimits`).
        ``imu_calibration`` replaces ``imu0/sensor.yaml`` (which is then not read). ``cameras``: the
        camN folders whose ``data.csv`` and ``tag_detections.csv`` are read (default: all); the
        others' ``sensor.yaml`` is still read (the rig names every calibrated camera), their data
        not (a mono run on a stereo recording; the dataset then has no images or detections of them).
        """
        mav0 = find_mav0(path)
        root = mav0.parent if mav0.name == "mav0" else mav0
        warnings: list[str] = []
        reports: dict[str, OrderReport] = {}
        skips: dict[str, int] = {}

        def note(rep: OrderReport) -> None:
            reports[rep.source] = rep
            if rep.n_dropped:
                skips["samples_out_of_order"] = skips.get("samples_out_of_order", 0) + rep.n_dropped
            if not rep.clean:
                warnings.append(f"{rep.source}: {rep.n_out_of_order} out-of-order and {rep.n_duplicates} "
                                f"duplicated timestamps; {rep.action} ({rep.n_dropped} dropped)")

        dirs = [c.name for c in mav0.iterdir() if c.is_dir() and _CAMERA_DIR.fullmatch(c.name)]
        wanted = None if cameras is None else frozenset(cameras)  # (`cameras` names the folders below)
        cameras = tuple(sorted(dirs, key=lambda n: int(n[3:])))
        imu_dir = mav0 / "imu0"
        if not cameras and not imu_dir.is_dir():
            raise DatasetError(f"{mav0}: neither imu0/ nor any camN/ folder; nothing to read")

        # IMU
        imu: ImuData | None = None
        imu_cal: ImuCalibration | None = None
        if imu_dir.is_dir():
            if not (imu_dir / "data.csv").exists():
                raise DatasetError(f"{imu_dir / 'data.csv'}: file not found; "
                                   "the imu0 folder needs its data.csv")
            imu, rep, n_invalid = read_imu_csv(imu_dir / "data.csv", on_disorder, imu_limits)
            note(rep)
            if n_invalid:
                skips["imu_samples_invalid"] = n_invalid
                lim = imu_limits or ImuLimits()
                warnings.append(f"{imu_dir / 'data.csv'}: {n_invalid} IMU samples non-finite or beyond "
                                f"+-{lim.max_gyro_rad_s:g} rad/s, +-{lim.max_accel_m_s2:g} m/s^2 dropped")
            if imu_calibration is not None:
                imu_cal = imu_calibration
            elif rig is not None:
                pass  # the given rig's IMU (imu0/sensor.yaml is not read)
            elif (imu_dir / "sensor.yaml").exists():
                imu_cal = read_euroc_imu(imu_dir / "sensor.yaml")
            elif rig is None:
                warnings.append(f"{imu_dir / 'sensor.yaml'}: not found; rig.imu is None (no IMU noise model)")

        # Cameras
        images: dict[str, ImageList] = {}
        tags: dict[str, TagTable] = {}
        missing: dict[str, tuple[str, ...]] = {}
        cams: list[CameraCalibration] = []
        used: list[str] = []
        for name in cameras:
            cdir = mav0 / name
            has_list, has_tags = (cdir / "data.csv").exists(), (cdir / "tag_detections.csv").exists()
            if wanted is not None and name not in wanted:  # its calibration only (docstring)
                has_list = has_tags = False
                if not (cdir / "sensor.yaml").exists():
                    continue
            elif not has_list and not has_tags:
                if not (cdir / "sensor.yaml").exists():
                    warnings.append(f"{cdir}: no data.csv, tag_detections.csv or sensor.yaml; folder ignored")
                    continue
                warnings.append(f"{cdir}: neither data.csv nor tag_detections.csv; the camera has no data")
            used.append(name)
            if has_list:
                il = read_image_list(cdir / "data.csv", on_disorder)
                note(il.report)
                on_disk = set(os.listdir(cdir / "data")) if (cdir / "data").is_dir() else set()
                present = np.array([f in on_disk for f in il.filenames], dtype=bool)
                if not present.all():
                    gone = tuple(f for f, ok in zip(il.filenames, present) if not ok)
                    missing[name] = gone
                    warnings.append(f"{cdir / 'data.csv'}: {len(gone)} of {len(il.filenames)} listed images "
                                    f"are missing in {cdir / 'data'} (first: {', '.join(gone[:3])}); skipped")
                    t_keep = il.t_ns[present]
                    t_keep.setflags(write=False)
                    il = ImageList(il.path, t_keep,
                                   tuple(f for f, ok in zip(il.filenames, present) if ok), il.report)
                images[name] = il
            if has_tags:
                tt = read_tag_detections_csv(cdir / "tag_detections.csv", name, on_disorder)
                note(tt.report)
                tags[name] = tt
            if rig is None:
                if not (cdir / "sensor.yaml").exists():
                    raise CalibrationError(f"{cdir / 'sensor.yaml'}: file not found; every camera folder "
                                           "needs its EuRoC sensor.yaml, or give the cameras' calibration "
                                           "with --calibration camchain.yaml (source.calibration)")
                cams.append(read_euroc_camera(cdir / "sensor.yaml", name))

        cameras = tuple(used)
        if rig is None:
            rig = SensorRig(imu_cal, tuple(cams))
        else:
            have = {c.name for c in rig.cameras}
            lacking = [n for n in cameras if n not in have]
            if lacking:  # the given calibration's cameras are the dataset's (``tagvio run --cameras``)
                warnings.append(f"{mav0}: cameras {lacking} have data but no calibration in the one given "
                                f"(it has {sorted(have)}); they are not read")
                cameras = tuple(n for n in cameras if n in have)
                images = {k: v for k, v in images.items() if k in have}
                tags = {k: v for k, v in tags.items() if k in have}
                missing = {k: v for k, v in missing.items() if k in have}

        gt, gt_source, gt_kind = cls._open_ground_truth(mav0, ground_truth, on_disorder, note, warnings,
                                                        skips)

        tmap: TagMap | None
        if isinstance(tag_map, TagMap):
            tmap = tag_map
        elif tag_map is not None:
            tmap = read_tag_map(tag_map)
        elif (root / "tags.yaml").exists():
            tmap = read_tag_map(root / "tags.yaml")
        elif (mav0 / "tags.yaml").exists():
            tmap = read_tag_map(mav0 / "tags.yaml")
        else:
            tmap = None
        return cls(root, mav0, rig, cameras, tmap, imu, images, tags, gt, gt_source, gt_kind, missing,
                   reports, warnings, skips)

    @staticmethod
    def _open_ground_truth(mav0: Path, choice: str, on_disorder: str, note: Callable[[OrderReport], None],
                           warnings: list[str], skips: dict[str, int]
                           ) -> tuple[GroundTruth | None, str | None, str | None]:
        if choice == "none":
            return None, None, None
        if choice == "auto":
            folder = next((f for f in GROUND_TRUTH_FOLDERS if (mav0 / f / "data.csv").exists()), None)
            if folder is None:
                return None, None, None
        else:
            folder = choice
            if not (mav0 / folder / "data.csv").exists():
                raise DatasetError(f"{mav0 / folder / 'data.csv'}: file not found (ground truth {choice!r} "
                                   f"asked for); use 'auto', 'none' or one of {list(GROUND_TRUTH_FOLDERS)}")
        if choice != "auto":  # asked for by name: what is wrong with it is an error
            gt, rep, kind = read_ground_truth_csv(mav0 / folder / "data.csv", on_disorder)
        else:
            try:
                gt, rep, kind, n_bad = read_ground_truth_csv_lenient(mav0 / folder / "data.csv", on_disorder)
            except DatasetError as exc:
                warnings.append(f"ground truth not used: {exc}")
                return None, None, None
            if n_bad:
                skips["ground_truth_rows_invalid"] = n_bad
                warnings.append(f"{mav0 / folder / 'data.csv'}: {n_bad} rows with NaN or infinite values "
                                "skipped")
        note(rep)
        yaml_path = mav0 / folder / "sensor.yaml"
        if yaml_path.exists():
            d = load_yaml_mapping(yaml_path)
            if d.get("T_BS") is not None:
                T_b_s = field_matrix4(d["T_BS"], yaml_path, "T_BS")
                if not np.allclose(T_b_s, np.eye(4), atol=1e-12):
                    gt = _ground_truth_to_body(gt, T_b_s, kind, yaml_path, warnings)
        return gt, folder, kind

    # ----------------------------------------------------------------------------------- access

    @property
    def has_imu(self) -> bool:
        return self._imu is not None and len(self._imu) > 0

    def imu(self) -> ImuData:
        """All IMU samples (read-only arrays); empty when the dataset has no ``imu0``."""
        if self._imu is None:
            z = np.zeros((0, 3))
            return ImuData(np.zeros(0, dtype=np.int64), z, z.copy())
        return self._imu

    def _camera(self, camera: str) -> None:
        if camera not in self.camera_names:
            raise DatasetError(f"{self.mav0}: no camera {camera!r}; "
                               f"the dataset has {list(self.camera_names)}")

    def image_times(self, camera: str) -> NDArray[np.int64]:
        """Times (t_ns) of the images of ``camera`` present on disk (empty without ``data.csv``)."""
        self._camera(camera)
        il = self._images.get(camera)
        return il.t_ns if il is not None else np.zeros(0, dtype=np.int64)

    def images(self, camera: str) -> Iterator[ImageMessage]:
        """The images of ``camera`` in time order, decoded lazily (``msg.image()``: grayscale uint8)."""
        self._camera(camera)  # raises now, not at the first next()
        il = self._images.get(camera)
        if il is None:
            return iter(())
        cal = next((c for c in self.rig.cameras if c.name == camera), None)
        shape = (cal.camera.height, cal.camera.width) if cal is not None else None
        return _image_iter(il, camera, self.mav0 / camera / "data", shape)

    def tag_detections(self, camera: str) -> list[TagDetectionsMessage] | None:
        """The detections of ``camera``'s ``tag_detections.csv``, one message per image that has any
        (images without detections have no rows, hence no message); None without the file."""
        self._camera(camera)
        tt = self._tags.get(camera)
        return tt.messages() if tt is not None else None

    def tag_family_names(self, cameras: Sequence[str] | None = None) -> dict[str, int]:
        """How many recorded detections name each family (as normalized by
        :func:`~tagvio.io.tagnames.normalize_family`: ``mit`` or an empty name stay as they are),
        over the ``tag_detections.csv`` of ``cameras`` (None: all)."""
        counts: dict[str, int] = {}
        for cam, tt in sorted(self._tags.items()):
            if cameras is None or cam in cameras:
                for fam in tt.families:
                    counts[fam] = counts.get(fam, 0) + 1
        return counts

    def ground_truth(self) -> GroundTruth | None:
        """Ground truth T_w_b (and v, biases where the folder has them, else NaN) or None."""
        return self._gt

    def stream(self, cameras: Sequence[str] | None = None, images: bool = True, tags: bool = True,
               ground_truth: bool = False, imu: bool = True,
               imu_tail_s: float | None = IMU_TAIL_S) -> Iterator[Record]:
        """One time-ordered generator over the chosen sensors (memory stays bounded: images lazy).

        At equal ``t_ns`` the order is IMU, tag detections, images, ground truth (cameras by name).
        With camera records in the stream, IMU samples later than ``imu_tail_s`` after the last of
        them are left out (None: all): nothing uses them, and an excerpt whose images were cut
        shorter than its IMU (the EuRoC micro excerpt: 4.7 s of images, 145 s of IMU) would spend
        most of its run reading and integrating them (:meth:`imu_after_cameras` counts them). The
        margin covers camera-IMU clock shifts (``timeshift_cam_imu``) and online time offsets of
        up to ``imu_tail_s``.
        """
        cams = list(self.camera_names if cameras is None else cameras)
        for c in cams:
            self._camera(c)
        sources: list[Iterator[Record]] = []
        if imu and self._imu is not None:
            n = len(self._imu) - self.imu_after_cameras(cams, images, tags, imu_tail_s)
            sources.append(_imu_iter(self._imu, n))
        if tags:
            sources.extend(_tag_iter(self._tags[c]) for c in cams if c in self._tags)
        if images:
            sources.extend(self.images(c) for c in cams)
        if ground_truth and self._gt is not None:
            sources.append(_gt_iter(self._gt))
        yield from heapq.merge(*sources, key=_record_time)

    def imu_after_cameras(self, cameras: Sequence[str], images: bool = True, tags: bool = True,
                          imu_tail_s: float | None = IMU_TAIL_S) -> int:
        """IMU samples later than ``imu_tail_s`` after the last image (``images``) or detection row
        (``tags``) of ``cameras``: those :meth:`stream` leaves out (0 without camera records)."""
        if imu_tail_s is None or self._imu is None:
            return 0
        ends = [int(il.t_ns.max()) for c in cameras if images and (il := self._images.get(c)) is not None
                and il.t_ns.size]
        ends += [int(tt.t_ns.max()) for c in cameras if tags and (tt := self._tags.get(c)) is not None
                 and tt.t_ns.size]
        if not ends:
            return 0
        cut = max(ends) + round(imu_tail_s * 1e9)
        return int(len(self._imu) - np.searchsorted(self._imu.t_ns, cut, side="right"))

    def summary(self) -> dict[str, object]:
        """Counts per sensor (for ``tagvio inspect`` and logs)."""
        out: dict[str, object] = {"path": str(self.root), "imu_samples": len(self.imu())}
        for c in self.camera_names:
            tt = self._tags.get(c)
            out[c] = {"images": int(self.image_times(c).shape[0]),
                      "missing_images": len(self.missing_images.get(c, ())),
                      "tag_frames": tt.n_frames if tt is not None else None,
                      "tag_detections": int(tt.t_ns.shape[0]) if tt is not None else None}
        out["ground_truth"] = len(self._gt) if self._gt is not None else None
        out["ground_truth_source"] = self.ground_truth_source
        out["tags_in_map"] = len(self.tag_map) if self.tag_map is not None else None
        return out


def _record_time(r: Record) -> int:
    return r.t_ns


def _imu_iter(d: ImuData, n: int) -> Iterator[ImuSample]:
    for i in range(n):
        yield ImuSample(int(d.t_ns[i]), d.gyro[i], d.accel[i])


def _image_iter(il: ImageList, camera: str, folder: Path, shape: tuple[int, int] | None
                ) -> Iterator[ImageMessage]:
    for t, fname in zip(il.t_ns, il.filenames):
        path = str(folder / fname)
        yield ImageMessage(int(t), camera, partial(read_image, path, shape), path)


def _tag_iter(tt: TagTable) -> Iterator[TagDetectionsMessage]:
    for k in range(tt.n_frames):
        yield tt.message(k)


def _gt_iter(gt: GroundTruth) -> Iterator[GroundTruthState]:
    for i in range(len(gt)):
        yield GroundTruthState(int(gt.t_ns[i]), gt.p_w_b[i], gt.q_w_b_xyzw[i], gt.v_w_b[i], gt.b_gyro[i],
                               gt.b_accel[i])


def _ground_truth_to_body(gt: GroundTruth, T_b_s: NDArray[np.float64], kind: str, yaml_path: Path,
                          warnings: list[str]) -> GroundTruth:
    """Express a pose-only ground truth of sensor s (a Vicon marker) as T_w_b = T_w_s T_s_b."""
    from tagvio.geometry.lie import se3_from_pos_quat_xyzw, se3_inv, se3_to_pos_quat_xyzw

    if kind == "full":
        raise DatasetError(f"{yaml_path}: T_BS is not the identity; full-state ground truth (with velocity "
                           "and biases) must be of the body frame itself")
    if kind == "position":
        warnings.append(f"{yaml_path}: T_BS is not the identity but the ground truth has positions only; "
                        "they are the sensor's (e.g. the Leica prism's), not the body's")
        return gt
    T_w_b = se3_from_pos_quat_xyzw(gt.p_w_b, gt.q_w_b_xyzw) @ se3_inv(T_b_s)
    p, q = se3_to_pos_quat_xyzw(T_w_b)
    for a in (p, q):
        a.setflags(write=False)
    return GroundTruth(gt.t_ns, p, q, gt.v_w_b, gt.b_gyro, gt.b_accel)


from tagvio.io.euroc_writer import EurocWriter  # noqa: E402  (re-export; the writer has its own module)
