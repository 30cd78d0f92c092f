"""A run folder in the Rerun viewer (the optional extra ``viz``: ``pip install 'tagvio[viz]'``).

Two steps, as evo splits its core from its tools:

- :func:`scene_of_run` gathers, with numpy only, what a run folder holds in the run's world frame
  (the tag map's, or the first gravity-aligned pose's): the smoothed trajectory with its times,
  the online one, the ground truth (aligned like ``tagvio evaluate``: the estimate's alignment
  inverted, so the reference is drawn where the estimate lives), the position error over time,
  the map points (``map.ply``), the tags (``tags_estimated.yaml``, else the input tag map named
  in ``summary.json``), the cameras (``calibration.yaml``) and the per-frame stage times
  (``timing.csv``).
- :func:`send_scene` logs a :class:`RunScene` into a Rerun recording: static geometry under
  ``world/`` (trajectories as line strips, map points, tag outlines with labels), the body pose
  over the timeline ``time`` (seconds since the first state) with each camera's frustum on it,
  and the time series ``error/position_m`` and ``timing/<stage>_ms``.

``tagvio view RUN [--save FILE.rrd]`` (``tagvio.cli.view``) opens the viewer or writes the file.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import EvaluationError, TagvioError
from tagvio.evaluation.evaluate import EvaluationConfig, evaluate_trajectories
from tagvio.evaluation.run_folder import RunFolder, find_reference
from tagvio.io.trajectory import Trajectory, read_trajectory

__all__ = ["CameraView", "RunScene", "require_rerun", "scene_of_run", "send_scene"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

TIMING_STAGES = ("frontend", "build", "optimization", "marginalization", "total")


@dataclass(frozen=True)
class CameraView:
    """One camera for its frustum: name, ``T_b_c`` (4, 4), intrinsics and resolution (px)."""

    name: str
    T_b_c: FloatArray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class RunScene:
    """What :func:`send_scene` draws (module docstring); positions in metres, world frame."""

    name: str
    t_ns: IntArray
    T_w_b: FloatArray
    online_p: FloatArray | None = None
    reference_p: FloatArray | None = None
    error_t_ns: IntArray | None = None
    error_m: FloatArray | None = None
    map_points: FloatArray | None = None
    tags: list[tuple[str, FloatArray]] = field(default_factory=list)
    cameras: list[CameraView] = field(default_factory=list)
    timing_t_ns: IntArray | None = None
    timing_ms: dict[str, FloatArray] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def _poses(tr: Trajectory) -> FloatArray:
    from scipy.spatial.transform import Rotation

    T = np.tile(np.eye(4), (len(tr), 1, 1))
    T[:, :3, :3] = Rotation.from_quat(tr.q_xyzw).as_matrix()
    T[:, :3, 3] = tr.p
    return T


def scene_of_run(run: RunFolder, reference: Trajectory | None = None, align: str = "se3") -> RunScene:
    """The scene of ``run`` (from :func:`~tagvio.evaluation.run_folder.read_run_folder`);
    ``reference``: the ground truth (default: the one named in ``summary.json``, if readable)."""
    notes = list(run.notes)
    est = run.best_trajectory
    if reference is None:
        ref_path = find_reference(run.path, run.summary)
        if ref_path is not None:
            try:
                reference = read_trajectory(ref_path)
            except TagvioError as exc:
                notes.append(f"ground truth {ref_path} not drawn: {exc}")
    ref_p = err_t = err = None
    if reference is not None:
        try:
            ev = evaluate_trajectories(est, reference, EvaluationConfig(align=align))
        except EvaluationError as exc:
            notes.append(f"ground truth not drawn: {exc}")
        else:
            a = ev.alignment  # p_ref = s R p_est + t: the reference into the estimate's world
            ref_p = (reference.p - a.t) @ a.R / a.s
            err_t = ev.association.t_est_ns
            err = np.linalg.norm(ev.T_est_aligned[:, :3, 3] - ev.association.T_ref[:, :3, 3], axis=1)
    timing_t = None
    timing: dict[str, FloatArray] = {}
    if run.timing is not None and run.timing_t_ns is not None:
        timing_t = run.timing_t_ns
        timing = {k: run.timing[k] for k in TIMING_STAGES if k in run.timing}
    return RunScene(
        name=run.name,
        t_ns=est.t_ns,
        T_w_b=_poses(est),
        online_p=run.trajectory_online.p if run.trajectory_online is not None else None,
        reference_p=ref_p,
        error_t_ns=err_t,
        error_m=err,
        map_points=run.map_points,
        tags=_tags(run, notes),
        cameras=_cameras(run.path / "calibration.yaml", notes),
        timing_t_ns=timing_t,
        timing_ms=timing,
        notes=notes,
    )


def _tags(run: RunFolder, notes: list[str]) -> list[tuple[str, FloatArray]]:
    from tagvio.io.tagmap import read_tag_map

    path = run.path / "tags_estimated.yaml"
    if not path.is_file():  # else the input tag map named in summary.json
        named = run.summary.get("tag_map")
        if not (isinstance(named, str) and named):
            return []
        path = run.path / named  # an absolute name stays as it is
        if not path.is_file():
            return []
    try:
        tm = read_tag_map(path)
    except TagvioError as exc:
        notes.append(f"tags not drawn: {exc}")
        return []
    return [(f"{t.family}:{t.tag_id}", t.corners_m()) for t in tm.tags]


def _cameras(path: Path, notes: list[str]) -> list[CameraView]:
    if not path.is_file():
        return []
    from tagvio.io.kalibr import read_kalibr_camchain

    try:
        cams = read_kalibr_camchain(path, check_chain=False)
    except TagvioError as exc:
        notes.append(f"cameras not drawn: {exc}")
        return []
    return [
        CameraView(c.name, np.asarray(c.T_b_c), c.camera.fx, c.camera.fy, c.camera.cx, c.camera.cy,
                   int(c.camera.width), int(c.camera.height))
        for c in cams
    ]


class RecordingLike(Protocol):
    """The part of ``rerun.RecordingStream`` that :func:`send_scene` uses."""

    def log(self, entity_path: str, entity: Any, *, static: bool = ...) -> None: ...

    def send_columns(self, entity_path: str, indexes: Any, columns: Any) -> None: ...


def require_rerun() -> Any:
    """The ``rerun`` module, or a :class:`TagvioError` saying how to install it."""
    try:
        import rerun
    except ImportError as exc:
        raise TagvioError(
            "the viewer needs the optional Rerun SDK: pip install 'tagvio[viz]' (or pip install rerun-sdk)"
        ) from exc
    return rerun


def send_scene(scene: RunScene, rec: RecordingLike) -> None:
    """Log ``scene`` into ``rec`` (a ``rerun.RecordingStream``; module docstring for the layout)."""
    rr = require_rerun()
    from scipy.spatial.transform import Rotation

    def strip(path: str, lines: list[FloatArray], rgb: list[int], labels: list[str]) -> None:
        rec.log(path, rr.LineStrips3D(lines, colors=[rgb], labels=labels), static=True)

    def series(path: str, t_ns: IntArray, values: FloatArray) -> None:
        index = rr.TimeColumn("time", duration=(t_ns - t0) * 1e-9)
        rec.send_columns(path, indexes=[index], columns=rr.Scalars.columns(scalars=values))

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    p = scene.T_w_b[:, :3, 3]
    strip("world/estimate", [p], [30, 120, 230], ["estimate"])
    if scene.online_p is not None:
        strip("world/online", [scene.online_p], [150, 150, 150], ["online"])
    if scene.reference_p is not None:
        strip("world/ground_truth", [scene.reference_p], [40, 170, 60], ["ground truth"])
    if scene.map_points is not None and len(scene.map_points):
        rec.log("world/map_points", rr.Points3D(scene.map_points, radii=0.01, colors=[[230, 140, 30]]),
                static=True)
    if scene.tags:
        strip("world/tags", [np.vstack([c, c[:1]]) for _, c in scene.tags], [200, 30, 30],
              [n for n, _ in scene.tags])
    t0 = int(scene.t_ns[0])
    quat = Rotation.from_matrix(scene.T_w_b[:, :3, :3]).as_quat()
    rec.send_columns("world/body", indexes=[rr.TimeColumn("time", duration=(scene.t_ns - t0) * 1e-9)],
                     columns=rr.Transform3D.columns(translation=p, quaternion=quat))
    for cam in scene.cameras:
        q = Rotation.from_matrix(cam.T_b_c[:3, :3]).as_quat()
        path = f"world/body/{cam.name}"
        rec.log(path, rr.Transform3D(translation=cam.T_b_c[:3, 3], quaternion=q), static=True)
        pinhole = rr.Pinhole(focal_length=[cam.fx, cam.fy], principal_point=[cam.cx, cam.cy],
                             resolution=[cam.width, cam.height], image_plane_distance=0.1)
        rec.log(path, pinhole, static=True)
    if scene.error_t_ns is not None and scene.error_m is not None:
        series("error/position_m", scene.error_t_ns, scene.error_m)
    if scene.timing_t_ns is not None:
        for k, v in scene.timing_ms.items():
            series(f"timing/{k}_ms", scene.timing_t_ns, v)
