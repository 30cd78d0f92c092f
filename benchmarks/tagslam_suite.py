"""TagSLAM's shared test cases through ``tagvio import tagslam`` and ``tagvio run``, against TagSLAM.

    python benchmarks/tagslam_suite.py                      # every shared case, MHE and full batch
    python benchmarks/tagslam_suite.py --cases 16 13 --modes mhe

For each case of ``../shared/data/tagslam_test/tests`` (bags decompressed once into a temporary
folder): import the configuration (with the bag), run the moving horizon estimator and/or the full
batch on the tag detections, and compare the trajectory with TagSLAM's odometry of the rig body
(``/tagslam/odom/body_<rig>`` in ``reference.bag``; TagSLAM's estimate, not ground truth), SE(3)
aligned and unaligned (the world frames are the same: TagSLAM's ``map``). A case the importer
refuses, or whose run configuration this tagvio cannot run, is a row with the reason.

``--known-cameras-only`` runs each case on the cameras whose pose ``camera_poses.yaml`` gives and
without odometry (``run_known_cameras.yaml`` beside the import): for a tagvio without
``estimator.extrinsics_unknown`` and the odometry keys, whose run configurations it cannot read.

Columns: states / frames with detections (frames in which a detection survives the source's
rules), states at frames with a known tag / frames with a known tag (the acceptance's denominator:
frames whose detections include a map tag or an already estimated tag,
:func:`tagvio.evaluation.coverage.frames_with_known_tags`; the JSON has it per camera too) and their
ratio (coverage), ATE median and p90 (mm, SE(3)-aligned), unaligned median, the corner reprojection RMS (px)
of tagvio's run and of TagSLAM's solution (its rig odometry, /tf of cameras and tags) on the same
detections (frames both estimated, tags both have; tagvio against the corners as its reader shifts
them, TagSLAM against the messages' corners, which it fitted), real-time factor; states / frames
whose detections include a map tag or a tag the run estimated at any time, and the worst per-frame
corner RMS of the frames before the estimator's start (the retroactive start's states) over the
run's median per-frame RMS (the JSON also has the worst of the first 3 s of states over the median,
``first_3s_rms_max_ratio``, the frames above 1.5x the median and the worst frame; and, under
``reprojection``, the same per-frame spread of both solutions on the same detections,
``tagvio_frames`` and ``tagslam_frames``). Prints a table and writes
benchmarks/results/tagslam_suite.json (rows of the cases and modes run replace theirs; the others
stay, each with its date).
"""

from __future__ import annotations

import argparse
import bz2
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
DATA = ROOT.parent / "shared" / "data" / "tagslam_test" / "tests"
OUT = ROOT / "benchmarks" / "results" / "tagslam_suite.json"
CASES = (2, 5, 6, 7, 8, 13, 15, 16, 21, 23)


def _case_folder(n: int, cache: Path) -> Path:
    src = DATA / f"test_{n}"
    out = cache / f"test_{n}"
    if not out.is_dir():
        out.mkdir(parents=True)
        for f in src.iterdir():
            if f.name.endswith(".bag.bz2"):
                with bz2.open(f, "rb") as fin, open(out / f.name[:-4], "wb") as fout:
                    shutil.copyfileobj(fin, fout, 1 << 20)
            elif f.is_file():
                shutil.copyfile(f, out / f.name)
    return out


def coverage(case: Path, cfg: Any) -> Any:
    """The frames with detections and the suite's denominator: the frames whose detections (after
    the source's rules) include a map tag or an already estimated tag
    (:func:`tagvio.evaluation.coverage.frames_with_known_tags`), in total and per camera."""
    from tagvio.evaluation.coverage import frames_with_known_tags
    from tagvio.io.tagmap import read_tag_map

    map_ids = {t.tag_id for t in read_tag_map(cfg.source.tag_map).tags} if cfg.source.tag_map else set()
    found = _frames(case, cfg)
    frames = [{c: [d.tag_id for d in m.detections] for c, (m, _) in msgs.items()} for _, msgs in found]
    cov = frames_with_known_tags(frames, map_ids, estimate_unknown_tags=cfg.estimator.estimate_unknown_tags)
    times = np.array([t for (t, _), ok in zip(found, cov.placeable_mask) if ok], dtype=np.int64)
    return cov, times


def states_at(run_dir: Path, times: np.ndarray, tol_ns: int = 1_000_000) -> int:
    """How many of the frames at ``times`` have a state in ``run_dir/trajectory.tum`` (within 1 ms)."""
    from tagvio.io.trajectory import read_trajectory

    t = read_trajectory(run_dir / "trajectory.tum").t_ns
    if not len(t) or not len(times):
        return 0
    i = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    d = np.minimum(np.abs(t[i] - times), np.abs(t[i - 1] - times))
    return int(np.count_nonzero(d <= tol_ns))


def _frames(case: Path, cfg: Any) -> list[tuple[int, dict[str, Any]]]:
    """The run's frames (time, camera -> detections after the source's rules), as tagvio forms them."""
    from tagvio.io.bag import BagSource, BagTopics
    from tagvio.io.bag_msgs import detector_offset
    from tagvio.pipeline.frames import FrameAssembler, PendingFrame

    topics = dict(cfg.source.topics.tags)
    cams = list(cfg.cameras or sorted(topics))
    topics = {c: t for c, t in topics.items() if c in cams}
    # the messages' corners as they are (TagSLAM fitted those); tagvio's are shifted as its reader does
    src = BagSource(
        case / "tag_detections.bag",
        topics=BagTopics(imu="", images={}, tags=topics, ground_truth=""),
        tag_pixel_offset=0.0,
    )
    asm = FrameAssembler(
        cams, cams, tolerance_ns=round(cfg.source.sync_tolerance_ms * 1e6), wait_for_imu=False,
        stamp_camera=cfg.source.frame_time_camera,
    )
    flt = cfg.source.tag_filter()
    out: list[tuple[int, dict[str, Any]]] = []

    def offset(m: Any) -> float:
        if cfg.source.tag_pixel_offset is not None:
            return float(cfg.source.tag_pixel_offset)
        return float(detector_offset(m.detections[0].family)) if m.detections else 0.0

    def take(items: list[Any]) -> None:
        for f in items:
            if isinstance(f, PendingFrame):
                msgs = {c: (flt.message(m), offset(m)) for c, m in f.records.items()}
                if any(m.detections for m, _ in msgs.values()):
                    out.append((f.t_ns, msgs))

    for rec in src.stream(images=False, tags=True):
        take(asm.push(rec))
    take(asm.flush())
    return out


def _reference_tf(case: Path) -> dict[tuple[str, str], np.ndarray]:
    from tagvio.io.bag_tf import last_transforms

    return last_transforms(case / "reference.bag")


def _poses_at(traj: Any, t_ns: int, max_diff_ns: int) -> np.ndarray | None:
    from tagvio.geometry.lie import se3_from_pos_quat_xyzw

    i = int(np.searchsorted(traj.t_ns, t_ns))
    best = None
    for j in (i - 1, i):
        if 0 <= j < len(traj.t_ns) and abs(int(traj.t_ns[j]) - t_ns) <= max_diff_ns:
            if best is None or abs(int(traj.t_ns[j]) - t_ns) < abs(int(traj.t_ns[best]) - t_ns):
                best = j
    return None if best is None else se3_from_pos_quat_xyzw(traj.p[best], traj.q_xyzw[best])


def reprojection(case: Path, cfg: Any, result: Any, run_dir: Path, ref: Any) -> dict[str, Any]:
    """Corner reprojection RMS (px) of tagvio's run and of TagSLAM's solution (its odometry of the
    rig, its /tf of cameras and tags) on the same detections: the frames both estimated and the
    tags both have. tagvio's projections are compared with the corners as its reader shifts them
    (``source.tag_pixel_offset``, by default the detector's), TagSLAM's with the messages' corners
    as they are (which it fitted). With static cameras (the import's ``swap``) the trajectories are
    of the moving tagged body and the tags are in its frame: the cameras stand at T_map_rig
    T_rig_cam (tagvio: the imported rig pose and its calibration; TagSLAM: its /tf)."""
    from tagvio.geometry.lie import se3_inv
    from tagvio.io.kalibr import read_kalibr_camchain
    from tagvio.io.tagmap import read_tag_map, tag_corners
    from tagvio.io.trajectory import read_trajectory

    cams = {c.name: c for c in read_kalibr_camchain(run_dir / "calibration.yaml")}
    tags = {t.tag_id: t for t in read_tag_map(run_dir / "tags_estimated.yaml").tags}
    est = read_trajectory(run_dir / "trajectory.tum")
    tf = _reference_tf(case)
    rig = result.rig_body
    swap = result.swap  # static cameras: the trajectories are of the tagged body, the cameras fixed
    ts_tags: dict[int, np.ndarray] = {}  # TagSLAM's T_map_tag (static tags) or T_obj_tag (swap)
    for (parent, child), T in tf.items():
        if not child.startswith("tag_"):
            continue
        if swap is not None and parent == swap.world_body:
            ts_tags[int(child[4:])] = T
        elif swap is None and ("map", parent) in tf:
            ts_tags[int(child[4:])] = tf[("map", parent)] @ T
    max_diff = int(cfg.evaluation.max_diff_ms * 1e6)
    errs: dict[str, list[float]] = {"tagvio": [], "tagslam": []}
    per_frame: dict[str, list[tuple[int, float]]] = {"tagvio": [], "tagslam": []}
    behind = 0
    for t_ns, msgs in _frames(case, cfg):
        n_before = len(errs["tagvio"])
        T_v, T_s = _poses_at(est, t_ns, 1_000_000), _poses_at(ref, t_ns, max_diff)
        if T_v is None or T_s is None:
            continue
        for cam, (msg, shift) in msgs.items():
            if cam not in cams or (rig, cam) not in tf:
                continue
            model = cams[cam].camera
            if swap is None:  # T_c_map of each solution, and what maps a tag's pose into the map
                T_c_w = {"tagvio": se3_inv(T_v @ cams[cam].T_b_c), "tagslam": se3_inv(T_s @ tf[(rig, cam)])}
                T_w_m = {"tagvio": np.eye(4), "tagslam": np.eye(4)}
            else:
                T_c_w = {
                    "tagvio": se3_inv(swap.T_map_rig @ cams[cam].T_b_c),
                    "tagslam": se3_inv(tf[("map", rig)] @ tf[(rig, cam)]),
                }
                T_w_m = {"tagvio": T_v, "tagslam": T_s}
            for det in msg.detections:
                spec = tags.get(det.tag_id)
                if spec is None or det.tag_id not in ts_tags:
                    continue
                c_t = tag_corners(spec.size)
                e: dict[str, np.ndarray] = {}
                for who, T_w_t, obs in (
                    ("tagvio", spec.T_m_t, det.corners + shift),
                    ("tagslam", ts_tags[det.tag_id], det.corners),
                ):
                    T = T_c_w[who] @ T_w_m[who] @ T_w_t
                    uv, valid = model.project((T[:3, :3] @ c_t.T + T[:3, 3:4]).T)
                    e[who] = np.where(valid, np.linalg.norm(uv - obs, axis=1), np.nan)
                if not (np.all(np.isfinite(e["tagvio"])) and np.all(np.isfinite(e["tagslam"]))):
                    behind += 1  # a corner behind a camera (or outside the model's range) in one solution
                    continue
                for who in errs:
                    errs[who].extend(e[who].tolist())
        if len(errs["tagvio"]) > n_before:
            for who in errs:
                a = np.asarray(errs[who][n_before:])
                per_frame[who].append((t_ns, float(np.sqrt(np.mean(a**2)))))
    if not errs["tagvio"]:
        return {"corners": 0, "detections_not_projected": behind}
    out: dict[str, Any] = {"corners": len(errs["tagvio"]), "detections_not_projected": behind}
    for who, v in errs.items():
        a = np.asarray(v)
        out[f"{who}_px"] = float(np.sqrt(np.mean(a**2)))
        out[f"{who}_median_px"] = float(np.median(a))
        out[f"{who}_frames"] = frame_spread(per_frame[who])
    return out


def frame_spread(rms: list[tuple[int, float]]) -> dict[str, Any]:
    """The per-frame corner RMS (px) of one solution ((t_ns, rms) per frame) against its median
    (issue 17's start-up criterion: within 1.5x): the median, the worst of the first 3 s and of
    the run over the median, how many frames exceed 1.5x, and the worst frame's time after the
    first."""
    if not rms:
        return {}
    v = np.array([r for _, r in rms])
    med = float(np.median(v))
    t0 = rms[0][0]
    first = v[np.array([t < t0 + 3_000_000_000 for t, _ in rms])]
    k = int(np.argmax(v))
    return {"median_px": med,
            "first_3s_max_ratio": float(first.max() / med) if med > 0 else None,
            "max_ratio": float(v.max() / med) if med > 0 else None,
            "frames_over_1_5x": int(np.count_nonzero(v > 1.5 * med)), "frames": len(v),
            "worst_s_after_first": (rms[k][0] - t0) * 1e-9}


def _reference(case: Path, rig: str) -> Any:
    from tagvio.io.bag import BagSource, BagTopics
    from tagvio.io.trajectory import Trajectory

    gt = BagSource(
        case / "reference.bag",
        topics=BagTopics(imu="", images={}, tags={}, ground_truth=f"/tagslam/odom/body_{rig}"),
    ).ground_truth()
    return Trajectory(gt.t_ns, gt.p_w_b, gt.q_w_b_xyzw)


def _ate(run: Path, ref: Any, max_diff_ms: float) -> dict[str, Any]:
    from tagvio.evaluation.evaluate import EvaluationConfig, evaluate_trajectories
    from tagvio.io.trajectory import read_trajectory

    est = read_trajectory(run / "trajectory.tum")
    out: dict[str, Any] = {}
    for align in ("se3", "none"):
        ev = evaluate_trajectories(
            est, ref, EvaluationConfig(align=align, max_diff_ms=float(max_diff_ms))
        )
        d = ev.to_dict()
        a = d["ate"]["translation_m"]
        out[align] = {
            "matched": d["matched_poses"],
            "median_m": a["median"],
            "rmse_m": a["rmse"],
            "max_m": a["max"],
            "p90_m": _p90(ev),
        }
    return out


def _p90(ev: Any) -> float | None:
    errs = ev.ate.trans_err_m
    return float(np.percentile(errs, 90)) if len(errs) else None


def _known_cameras_only(run_yaml: Path, result: Any) -> Path:
    """A copy of ``run.yaml`` on the cameras whose pose TagSLAM's files give, without odometry:
    what this tagvio runs where ``estimator.extrinsics_unknown`` / the odometry keys are missing."""
    import yaml

    d = yaml.safe_load(run_yaml.read_text())
    known = [c.name for c in result.cameras if c.name not in result.extrinsics_unknown]
    d["cameras"] = known
    d["estimator"].pop("extrinsics_unknown", None)
    for k in ("odometry_sigma_pos_m", "odometry_sigma_rot_rad"):
        d["estimator"].pop(k, None)
    d["source"].pop("odometry_frame", None)
    d["source"]["topics"].pop("odometry", None)
    d["source"]["topics"]["tags"] = {c: t for c, t in d["source"]["topics"]["tags"].items() if c in known}
    out = run_yaml.with_name("run_known_cameras.yaml")
    out.write_text(yaml.safe_dump(d, sort_keys=False))
    return out


def _first_state_ns(run_dir: Path) -> int | None:
    """The time of the frame the moving horizon estimator started at (timing.csv's status)."""
    import csv

    try:
        with open(run_dir / "timing.csv", newline="") as f:
            rows = list(csv.reader(f))[1:]
    except OSError:
        return None
    return next((int(r[1]) for r in rows if r and r[-1].startswith("ok")), None)


def estimable(case: Path, cfg: Any, run_dir: Path, map_ids: set[int], t_start: int | None,
              swap: Any = None) -> dict[str, Any]:
    """The frames a run could give a state (issue 17's measure): those whose detections include a
    map tag or a tag the run estimated; how many got one; and the per-frame corner RMS (px) of
    tagvio's states: the run's median and the worst of the frames before ``t_start`` (where the
    moving horizon estimator started: the retroactive start's frames), as a ratio to that median."""
    from tagvio.geometry.lie import se3_inv
    from tagvio.io.kalibr import read_kalibr_camchain
    from tagvio.io.tagmap import read_tag_map, tag_corners
    from tagvio.io.trajectory import read_trajectory

    cams = {c.name: c for c in read_kalibr_camchain(run_dir / "calibration.yaml")}
    tags = {t.tag_id: t for t in read_tag_map(run_dir / "tags_estimated.yaml").tags}
    est = read_trajectory(run_dir / "trajectory.tum")
    known = map_ids | set(tags)
    frames = _frames(case, cfg)
    n_est = n_with = 0
    rms: list[tuple[int, float]] = []
    for t_ns, msgs in frames:
        if not any(d.tag_id in known for m, _ in msgs.values() for d in m.detections):
            continue
        n_est += 1
        T = _poses_at(est, t_ns, 1_000_000)
        if T is None:
            continue
        if swap is not None:  # the trajectory is T_map_obj = T_map_rig inv(T_obj_rig): the rig's pose
            T = se3_inv(T) @ swap.T_map_rig
        n_with += 1
        e: list[np.ndarray] = []
        for cam, (msg, shift) in msgs.items():
            if cam not in cams:
                continue
            T_c_w = se3_inv(T @ cams[cam].T_b_c)
            for det in msg.detections:
                spec = tags.get(det.tag_id)
                if spec is None:
                    continue
                Tct = T_c_w @ spec.T_m_t
                c_t = tag_corners(spec.size)
                uv, valid = cams[cam].camera.project((Tct[:3, :3] @ c_t.T + Tct[:3, 3:4]).T)
                if np.all(valid):
                    e.append(np.linalg.norm(uv - (det.corners + shift), axis=1))
        if e:
            rms.append((t_ns, float(np.sqrt(np.mean(np.concatenate(e) ** 2)))))
    out: dict[str, Any] = {"frames_estimable": n_est, "frames_estimable_with_state": n_with}
    if rms:
        med = float(np.median([r for _, r in rms]))
        early = [r for t, r in rms if t_start is not None and t < t_start]
        later = [r for t, r in rms if t_start is None or t >= t_start]
        first = [r for t, r in rms if t < rms[0][0] + 3_000_000_000]  # the run's first 3 s of states
        worst = max(range(len(rms)), key=lambda k: rms[k][1])
        out.update({"frame_rms_median_px": med, "prestart_frames": len(early),
                    "prestart_rms_max_ratio": max(early) / med if early and med > 0 else None,
                    "prestart_rms_p95_ratio": float(np.percentile(early, 95)) / med if early and med > 0
                    else None,
                    "first_3s_rms_max_ratio": max(first) / med if med > 0 else None,
                    "frames_over_1_5x_median": sum(r > 1.5 * med for _, r in rms),
                    "worst_frame": {"t_ns": rms[worst][0], "rms_px": rms[worst][1],
                                    "s_after_first_state": (rms[worst][0] - rms[0][0]) * 1e-9},
                    "later_rms_max_ratio": max(later) / med if later and med > 0 else None,
                    "later_rms_p95_ratio": float(np.percentile(later, 95)) / med if later and med > 0
                    else None})
    return out


def run_case(n: int, cache: Path, modes: list[str], known_only: bool = False) -> list[dict[str, Any]]:
    from tagvio.errors import TagvioError
    from tagvio.interop import import_tagslam, read_bag_info, read_tagslam, write_import
    from tagvio.pipeline.config import load_run_config
    from tagvio.pipeline.runner import run

    case = _case_folder(n, cache)
    imp = cache / f"import_{n}"
    rows: list[dict[str, Any]] = []
    try:
        result = import_tagslam(read_tagslam(case), read_bag_info(case / "tag_detections.bag"))
        write_import(result, imp, case)
    except TagvioError as exc:
        return [{"case": n, "mode": m, "error": f"import: {exc}"} for m in modes]
    run_yaml = imp / "run.yaml"
    if known_only and (result.extrinsics_unknown or "odometry" in result.run["source"]["topics"]):
        run_yaml = _known_cameras_only(run_yaml, result)
    try:
        cfg = load_run_config(run_yaml)
    except TagvioError as exc:
        return [{"case": n, "mode": m, "error": f"run.yaml: {exc}"} for m in modes]
    cov, known_times = coverage(case, cfg)
    ref = _reference(case, result.trajectory_body)
    t_start: int | None = None  # where the moving horizon estimator started (its run's timing.csv)
    for mode in modes:
        out = cache / f"run_{n}_{mode}"
        shutil.rmtree(out, ignore_errors=True)
        row: dict[str, Any] = {
            "case": n,
            "mode": mode,
            "cameras": len(cfg.cameras or result.cameras),
            "config": run_yaml.name,
            "frames_with_detections": cov.frames,
            "frames_with_known_tag": cov.placeable,
            "frames_with_known_tag_per_camera": dict(cov.per_camera),
            "unsupported": list(result.unsupported),
        }
        t0 = time.perf_counter()
        try:
            res = run(case / "tag_detections.bag", out, cfg.with_overrides(full_batch=(mode == "batch")))
        except TagvioError as exc:
            row["error"] = f"run: {exc}"
            rows.append(row)
            continue
        s = res.summary
        row.update(
            {
                "states": s["states"],
                "states_at_known_tag_frames": states_at(out, known_times),
                "frames": s["frames"],
                "status": s["status"],
                "real_time_factor": s["real_time_factor"],
                "wall_s": time.perf_counter() - t0,
                "reprojection_rms_px": s.get("reprojection_rms_px"),
            }
        )
        row["coverage"] = cov.ratio(row["states_at_known_tag_frames"])
        try:
            if mode == "mhe":
                t_start = _first_state_ns(out)
            row["estimable"] = estimable(case, cfg, out, {t.tag_id for t in result.tag_map.tags}, t_start,
                                         result.swap)
        except (TagvioError, KeyError, ValueError) as exc:
            row["estimable_error"] = f"{type(exc).__name__}: {exc}"
        try:
            row["ate"] = _ate(out, ref, float(cfg.evaluation.max_diff_ms))
        except TagvioError as exc:
            row["ate_error"] = str(exc)
        try:
            row["reprojection"] = reprojection(case, cfg, result, out, ref)
        except (TagvioError, KeyError, ValueError) as exc:
            row["reprojection_error"] = f"{type(exc).__name__}: {exc}"
        rows.append(row)
    return rows


def _fmt(row: dict[str, Any]) -> str:
    head = f"{row['case']:>4} {row['mode']:<5}"
    if "error" in row:
        return f"{head}  {row['error'][:150]}"
    a = row.get("ate", {})
    se3, none = a.get("se3", {}), a.get("none", {})

    def mm(v: Any) -> str:
        return f"{1e3 * v:8.1f}" if isinstance(v, float) else f"{'-':>8}"

    rep = row.get("reprojection", {})
    c = row.get("coverage")
    est = row.get("estimable", {})
    cov = f"{100 * c:5.1f}%" if isinstance(c, float) else f"{'-':>6}"

    def px(v: Any) -> str:
        return f"{v:7.3f}" if isinstance(v, float) else f"{'-':>7}"

    return (
        f"{head} {row['cameras']:>4} {row['states']:>6}/{row['frames_with_detections']:<6} "
        f"{row.get('states_at_known_tag_frames', '-'):>6}/{row.get('frames_with_known_tag', '-'):<6} {cov} "
        f"{mm(se3.get('median_m'))} {mm(se3.get('p90_m'))} {mm(none.get('median_m'))} "
        f"{px(rep.get('tagvio_px'))} {px(rep.get('tagslam_px'))} {row['real_time_factor']:6.2f} "
        f"{est.get('frames_estimable_with_state', '-'):>6}/{est.get('frames_estimable', '-'):<6} "
        f"{px(est.get('prestart_rms_max_ratio'))}"
    )


def _merged(path: Path, rows: list[dict[str, Any]], known_only: bool) -> dict[str, Any]:
    """The JSON to write: these rows, and the rows of other cases and modes already in ``path``
    (a run of some cases keeps the others' results; each row has its own ``date``)."""
    now = time.strftime("%Y-%m-%d %H:%M")
    for r in rows:
        r.setdefault("date", now)
    kept: list[dict[str, Any]] = []
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except ValueError:
            old = {}
        if old.get("known_cameras_only", False) == known_only:
            done = {(r["case"], r["mode"]) for r in rows}
            kept = [r for r in old.get("rows", []) if (r.get("case"), r.get("mode")) not in done]
            for r in kept:
                r.setdefault("date", old.get("date"))
    order = {n: i for i, n in enumerate(CASES)}
    merged = sorted(kept + rows, key=lambda r: (order.get(r["case"], len(order)), r["mode"] != "mhe"))
    return {
        "date": now,
        "host": platform.node(),
        "python": platform.python_version(),
        "known_cameras_only": known_only,
        "rows": merged,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, nargs="*", default=list(CASES))
    ap.add_argument("--modes", nargs="*", default=["mhe", "batch"], choices=["mhe", "batch"])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--known-cameras-only",
        action="store_true",
        help="run on the cameras with a pose in camera_poses.yaml, without odometry (for a tagvio "
        "without estimator.extrinsics_unknown and the odometry keys)",
    )
    args = ap.parse_args()
    if not DATA.is_dir():
        print(f"TagSLAM's test cases not found at {DATA}")
        return 1
    from tagvio.threads import limit_blas_threads

    limit_blas_threads()
    rows: list[dict[str, Any]] = []
    print(
        "case mode  cams states/frames-w-det known/frames-w-known-tag   cov  ATE med  ATE p90  unalign  "
        "rms px: tagvio TagSLAM    RTF  states/estimable  prestart rms"
    )
    print(
        "                                  (known: states at frames with a map or estimated tag; "
        "mm against TagSLAM's odometry; unalign: no alignment; estimable: frames seeing a map tag or "
        "a tag the run estimated at any time; prestart rms: worst per-frame RMS before the start / median)"
    )
    with tempfile.TemporaryDirectory(prefix="tagslam_suite_") as tmp:
        for n in args.cases:
            for row in run_case(n, Path(tmp), args.modes, args.known_cameras_only):
                print(_fmt(row), flush=True)
                rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(_merged(args.out, rows, args.known_cameras_only), indent=1, default=str))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
