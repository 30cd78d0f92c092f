"""TagSLAM's configuration as tagvio's files: ``camchain.yaml`` (Kalibr), ``tags.yaml`` and ``run.yaml``.

:func:`import_tagslam` maps what :func:`~tagvio.interop.tagslam_files.read_tagslam` read (and, given
the bag, its topics and stamps) to tagvio's calibration, tag map and run configuration;
:func:`write_import` writes the three files. ``docs/tagslam.md`` is the user's table of what maps
to what. In short:

- The rig body (the ``rig_body`` of the cameras, moving) is tagvio's body frame b; its trajectory
  is comparable to TagSLAM's ``/tagslam/odom/body_<rig>``. TagSLAM's fixed frame ``map`` is
  tagvio's world (tag map) frame.
- Tags of static bodies with a pose go into ``tags.yaml`` at T_map_tag = T_map_body T_body_tag,
  with the body's and the tag's noise propagated to the first order into a per-tag prior
  (``position_sigma_m`` per map axis, ``rotation_sigma_rad`` per tag axis); tags of static bodies
  whose pose is unknown (and tags seen but listed nowhere, with a default body) are estimated by
  tagvio with their sizes (``estimator.tag_size_m``, ``estimator.tag_sizes_m``).
- Camera poses (T_rig_cam) become ``T_cam_imu = inv(T_rig_cam)``; a camera without one gets an
  identity placeholder and is listed in ``estimator.extrinsics_unknown``.
- Tags on moving bodies, ``ignore_tags``, ``squash`` and ``tag_id_remap`` become the source-level
  filters ``source.ignore_tags``, ``source.tag_ids`` and ``source.tag_id_remap``.

What has no counterpart is listed by name in :attr:`TagslamImport.unsupported`, never dropped
silently. Static cameras watching a moving tagged body run with the roles swapped
(:mod:`tagvio.interop.tagslam_swap`). Configurations with nothing tagvio can run (static cameras and
no moving tagged body, say) raise
:class:`~tagvio.errors.ConfigError` saying why.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.geometry.lie import se3_to_pos_quat_xyzw
from tagvio.interop.tagslam_bag import BagInfo, match_topic, median_period_ns, require_topic, sync_sets
from tagvio.interop.tagslam_files import TagslamBody, TagslamCamera, TagslamFiles
from tagvio.interop.tagslam_map import tag_map_and_rules, time_rules
from tagvio.interop.tagslam_swap import RoleSwap, swap_roles
from tagvio.io.calibration import CameraCalibration
from tagvio.io.kalibr import write_kalibr_camchain
from tagvio.io.tagmap import TagMap, write_tag_map
from tagvio.io.yamlio import write_text_atomic

__all__ = ["TagslamImport", "import_tagslam", "write_import"]

FloatArray = NDArray[np.float64]

#: Camera pose sigmas at or below these (rad, m) are taken as exact: TagSLAM's usual ``R`` of
#: 1e6 on the diagonal means 1e-6.
FIXED_EXTRINSIC_SIGMA = 1e-3
#: The random walk's sigmas (m and rad per sqrt(s)) for a rig TagSLAM gives no motion model
#: (neither fake odometry nor odometry alone): a weight of 1e-6 per second against corner weights
#: of 1 / pixel_noise^2, which moves test_16's full batch fit by under 1e-12 px (1 m/sqrt(s), tagvio's
#: default, made it 0.04 % worse than TagSLAM's).
NO_MOTION_MODEL_SIGMA = 1e3
#: TagSLAM solver settings that steer its own optimizer (iSAM2, subgraphs); tagvio's estimator
#: has its own and they have no meaning there.
SOLVER_SETTINGS = (
    "optimizer_mode",
    "minimum_viewing_angle",
    "max_num_incremental_opt",
    "max_subgraph_error",
    "subgraph_abs_prior_position_noise",
    "subgraph_abs_prior_rotation_noise",
    "sync_queue_size",
)


@dataclass(frozen=True)
class TagslamImport:
    """The result of an import: what to write, and what the user must know."""

    rig_body: str
    cameras: tuple[CameraCalibration, ...]
    tag_topics: Mapping[str, str]
    image_topics: Mapping[str, str]
    tag_map: TagMap
    run: Mapping[str, Any]
    extrinsics_unknown: tuple[str, ...]
    mapped: tuple[str, ...]
    unsupported: tuple[str, ...]
    ignored: tuple[str, ...]
    swap: RoleSwap | None = None  # static cameras watching a moving tagged body: roles swapped

    @property
    def trajectory_body(self) -> str:
        """The TagSLAM body whose trajectory the run writes: the rig body, or, with static
        cameras, the moving tagged body."""
        return self.swap.world_body if self.swap is not None else self.rig_body

    @property
    def reference_topic(self) -> str:
        """TagSLAM's odometry of that body in its output bag: the trajectory to compare with."""
        return f"/tagslam/odom/body_{self.trajectory_body}"


def _sigmas(cov: FloatArray) -> FloatArray:
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


def _rig_body(files: TagslamFiles, unsupported: list[str]) -> tuple[TagslamBody, list[TagslamCamera]]:
    by_body: dict[str, list[TagslamCamera]] = {}
    for c in files.cameras:
        by_body.setdefault(c.rig_body, []).append(c)
    # every camera static: swap_roles made the camera body the moving one
    moving = [n for n in by_body if not files.body(n).is_static]  # type: ignore[union-attr]
    moving.sort(key=lambda n: -len(by_body[n]))
    rig = files.body(moving[0])
    assert rig is not None
    for name, cams in by_body.items():
        if name != rig.name:
            unsupported.append(
                f"cameras {', '.join(c.name for c in cams)} on body {name!r}: tagvio runs one "
                f"camera rig (the moving body {rig.name!r}); these cameras are left out"
            )
    return rig, by_body[rig.name]


def _extrinsics(
    cams: list[TagslamCamera], files: TagslamFiles, run_est: dict[str, Any], mapped: list[str]
) -> tuple[list[FloatArray], list[str]]:
    poses_file = files.folder / "camera_poses.yaml"
    if not any(c.pose is not None for c in cams):
        raise ConfigError(
            f"{poses_file}: no camera of the rig body {cams[0].rig_body!r} has a pose; the rig's "
            "frame is that of its cameras (TagSLAM refuses this too): give at least one camera's "
            "pose (identity for the camera that defines the rig frame)"
        )
    T_b_c: list[FloatArray] = []
    unknown: list[str] = []
    estimated: list[str] = []
    prior_rot, prior_pos = 0.0, 0.0
    for c in cams:
        if c.pose is None:
            unknown.append(c.name)
            T_b_c.append(np.eye(4))
            continue
        T_b_c.append(c.pose.T)
        if c.pose.cov is not None:
            s = _sigmas(c.pose.cov)
            if s[:3].max() > FIXED_EXTRINSIC_SIGMA or s[3:].max() > FIXED_EXTRINSIC_SIGMA:
                estimated.append(c.name)
                prior_rot, prior_pos = max(prior_rot, float(s[:3].max())), max(prior_pos, float(s[3:].max()))
    if unknown:
        run_est["extrinsics_unknown"] = unknown
        mapped.append(
            f"cameras without a pose in camera_poses.yaml ({', '.join(unknown)}): extrinsics "
            "estimated from scratch (estimator.extrinsics_unknown; identity placeholder in camchain.yaml)"
        )
    if estimated:
        run_est["estimate_extrinsics"] = estimated
        run_est["extrinsic_prior_sigma_rot_rad"] = prior_rot
        run_est["extrinsic_prior_sigma_pos_m"] = prior_pos
        mapped.append(
            f"camera poses with noise ({', '.join(estimated)}): estimated with a prior of "
            f"{prior_rot:.3g} rad / {prior_pos:.3g} m (the largest sigma of camera_poses.yaml's R)"
        )
    return T_b_c, unknown


def _topic(name: str, bag: BagInfo | None, what: str, mapped: list[str]) -> str:
    if bag is not None:
        found = require_topic(bag, name, what)
        if found != name:
            mapped.append(f"{what} topic {name!r} is {found!r} in the bag")
        return found
    if not name.startswith("/"):
        mapped.append(
            f"{what} topic {name!r} is relative: written as '/{name}' (ROS resolves it in the root "
            "namespace); give --bag to match it with the bag's topics"
        )
        return "/" + name
    return name


def _sync(
    files: TagslamFiles, topics: Mapping[str, str], bag: BagInfo | None, mapped: list[str]
) -> tuple[float, float, int | None]:
    """``(sync_tolerance_ms, evaluation max_diff_ms, frame period ns or None)``."""
    approx = bool(files.parameters.get("use_approximate_sync", False))
    stamps = {c: bag.stamps[t] for c, t in topics.items() if bag is not None and t in bag.stamps}
    period = max((median_period_ns(s) for s in stamps.values()), default=0) or None
    if len(topics) < 2:
        return 1.0, 10.0, period
    if not approx:
        if stamps and len(stamps) == len(topics):
            sets = sync_sets(stamps, approximate=False)
            left = ", ".join(f"{c} {n}" for c, n in sets.unmatched.items() if n)
            mapped.append(
                f"exact sync (TagSLAM's default): {len(sets.sets)} frames with every camera at one "
                f"stamp (source.sync_tolerance_ms 0)"
                + (
                    f"; messages without a partner ({left}) are frames of their own in tagvio, "
                    "TagSLAM drops them"
                    if left
                    else ""
                )
            )
        else:
            mapped.append("exact sync (TagSLAM's default): source.sync_tolerance_ms 0")
        return 0.0, 10.0, period
    if stamps and len(stamps) == len(topics) and period:
        sets = sync_sets(stamps, approximate=True)
        tol_ns = min(max(2 * sets.max_spread_ns, 1_000_000), int(0.45 * period))
        tol = round(tol_ns / 1e6, 3)
        mapped.append(
            f"use_approximate_sync: {len(sets.sets)} frames of every camera, spread up to "
            f"{sets.max_spread_ns / 1e6:.1f} ms: source.sync_tolerance_ms {tol} (frame period "
            f"{period / 1e6:.1f} ms); a frame takes the stamp of {next(iter(topics))}, as TagSLAM's "
            f"(its first camera; source.frame_time_camera), and so do the odometry's relative poses"
        )
        return tol, float(max(10, math.ceil(sets.max_spread_ns / 1e6) + 1)), period
    mapped.append(
        "use_approximate_sync without the bag: source.sync_tolerance_ms 50 assumed (give --bag to "
        "measure the cameras' spread)"
    )
    return 50.0, 50.0, period


def _odometry(
    files: TagslamFiles,
    rig: TagslamBody,
    bag: BagInfo | None,
    period_ns: int | None,
    use: bool,
    src: dict[str, Any],
    est: dict[str, Any],
    mapped: list[str],
    unsupported: list[str],
) -> None:
    for b in files.bodies:
        if b.odom_topic and b.name != rig.name:
            unsupported.append(f"bodies.{b.name}.odom_topic: odometry of a body other than the rig")
    dt = (period_ns or 100_000_000) / 1e9
    dt_note = "" if period_ns else " (frame period unknown without --bag: 0.1 s assumed)"
    if rig.odom_topic:
        missing = bag is not None and match_topic(rig.odom_topic, bag.names) is None
        if not use:
            mapped.append(f"bodies.{rig.name}.odom_topic {rig.odom_topic!r} left out (--no-odometry)")
        elif missing:
            unsupported.append(
                f"bodies.{rig.name}.odom_topic {rig.odom_topic!r} is not in the bag: the run "
                "uses the tags alone"
            )
        else:
            topic = _topic(rig.odom_topic, bag, "odometry", mapped)
            src.setdefault("topics", {})["odometry"] = topic
            p, q = se3_to_pos_quat_xyzw(rig.T_body_odom)
            src["odometry_frame"] = {
                "position": [float(v) for v in p],
                "quat_xyzw": [float(v) for v in q],
            }
            if rig.odom_translation_noise > 0 and rig.odom_rotation_noise > 0:
                est["odometry_sigma_pos_m"] = rig.odom_translation_noise
                est["odometry_sigma_rot_rad"] = rig.odom_rotation_noise
                how = "odom_translation_noise / odom_rotation_noise"
            else:
                floor = 1e-6  # tagvio's sigmas are positive; TagSLAM allows a floor of 0
                est["odometry_noise"] = "adaptive"
                est["odometry_accel_min_mps2"] = max(rig.odom_acceleration, floor)
                est["odometry_accel_max_mps2"] = max(rig.odom_acceleration_max, floor)
                est["odometry_angular_accel_min_radps2"] = max(rig.odom_angular_acceleration, floor)
                est["odometry_angular_accel_max_radps2"] = max(rig.odom_angular_acceleration_max, floor)
                how = (
                    f"TagSLAM's adaptive noise (estimator.odometry_noise adaptive): the deviation from "
                    f"constant velocity, clamped to odom_acceleration {rig.odom_acceleration:g} .. "
                    f"{rig.odom_acceleration_max:g} m/s^2 and odom_angular_acceleration "
                    f"{rig.odom_angular_acceleration:g} .. {rig.odom_angular_acceleration_max:g} rad/s^2 "
                    "times dt^2"
                )
            mapped.append(
                f"odometry {topic} (T_body_odom in source.odometry_frame) between consecutive "
                f"states, sigmas from {how}"
            )
    if rig.fake_odom_translation_noise > 0 and rig.fake_odom_rotation_noise > 0:
        est["motion_sigma_pos"] = rig.fake_odom_translation_noise / math.sqrt(dt)
        est["motion_sigma_rot"] = rig.fake_odom_rotation_noise / math.sqrt(dt)
        mapped.append(
            f"fake odometry of {rig.name!r}: tagvio's random-walk motion model, sigma per frame "
            f"{rig.fake_odom_translation_noise:g} m / {rig.fake_odom_rotation_noise:g} rad at dt "
            f"{dt:.3g} s{dt_note}"
        )
    else:  # TagSLAM ties the rig's poses by their measurements alone (and the odometry, if any)
        est["motion_sigma_pos"] = NO_MOTION_MODEL_SIGMA
        est["motion_sigma_rot"] = NO_MOTION_MODEL_SIGMA
        mapped.append(
            f"no fake odometry for {rig.name!r}: TagSLAM has no motion model between the rig's poses; "
            f"tagvio's random walk is kept at a negligible {NO_MOTION_MODEL_SIGMA:g} m and rad per "
            "sqrt(s) (estimator.motion_sigma_pos, _rot), which keeps every state determined where a "
            "frame sees only tags being mapped"
        )


def _parameters(
    files: TagslamFiles,
    rig: TagslamBody,
    cams: list[TagslamCamera],
    est: dict[str, Any],
    mapped: list[str],
    unsupported: list[str],
    ignored: list[str],
) -> None:
    par = files.parameters
    if "pixel_noise" in par:
        est["pixel_sigma_px"] = float(par["pixel_noise"])
        mapped.append(f"pixel_noise {par['pixel_noise']:g}: estimator.pixel_sigma_px")
    # TagSLAM's graph is a least-squares fit of every corner it was given: so is the full batch's
    # second stage without batch_outlier_px (measured on test_7: 2.48 px RMS over all corners,
    # below TagSLAM's 3.14; with tagvio's default of 10 px, 3.52 px, median 0.27 against 0.98).
    est["batch_outlier_px"] = None
    mapped.append(
        "TagSLAM fits every corner by least squares (no outlier rejection): estimator.batch_outlier_px "
        "null, the full batch's second stage fits every detection (set 10 to leave out detections "
        "reprojecting beyond 10 px, tagvio's default)"
    )
    area = par.get("minimum_tag_area")
    if area:
        est["min_tag_side_px"] = math.sqrt(float(area))
        mapped.append(
            f"minimum_tag_area {area:g} px^2: estimator.min_tag_side_px {math.sqrt(float(area)):.3g} "
            "(the side of a square of that area; tagvio tests the shortest side)"
        )
    for k in SOLVER_SETTINGS:
        if k in par:
            ignored.append(f"tagslam_parameters.{k} (TagSLAM's optimizer; tagvio's estimator has its own)")
    for k in sorted(
        set(par) - set(SOLVER_SETTINGS) - {"pixel_noise", "minimum_tag_area", "use_approximate_sync"}
    ):
        unsupported.append(f"tagslam_parameters.{k}")
    if files.amnesia:
        unsupported.append(
            "amnesia: true (TagSLAM forgets the graph at every frame); tagvio estimates as usual"
        )
    if files.max_hamming_distance is not None:
        unsupported.append("max_hamming_distance: tagvio's detection records carry no Hamming distance")
    for b in files.bodies:
        if b.max_hamming_distance is not None:
            unsupported.append(
                f"bodies.{b.name}.max_hamming_distance: tagvio's detection records carry no Hamming distance"
            )
        unsupported.extend(b.unused_keys)
    for c in cams:
        if c.wiggle is not None and max(c.wiggle) > 0:
            unsupported.append(
                f"{c.name}.wiggle_rotation/wiggle_translation: tagvio's extrinsics are rigid, "
                "they do not wiggle per frame"
            )
        unsupported.extend(k for k in c.unused_keys)
    unsupported.extend(f"tagslam.yaml: {k}" for k in files.other_keys)


def import_tagslam(
    files: TagslamFiles, bag: BagInfo | None = None, *, odometry: bool = True
) -> TagslamImport:
    """Map a TagSLAM configuration (and, given, its bag's topics and stamps) to tagvio's files."""
    mapped: list[str] = []
    unsupported: list[str] = []
    ignored: list[str] = []
    swapped = swap_roles(files, mapped, unsupported)
    swap = None
    if swapped is not None:
        files, swap = swapped
    rig, cams = _rig_body(files, unsupported)
    if swap is None:
        mapped.append(
            f"rig body {rig.name!r} (the cameras' rig_body) is tagvio's body frame: its trajectory is "
            f"comparable to /tagslam/odom/body_{rig.name}"
        )
    est: dict[str, Any] = {}
    src: dict[str, Any] = {}
    T_b_c, unknown = _extrinsics(cams, files, est, mapped)
    kalibr = all(re.fullmatch(r"cam\d+", c.name) for c in cams)
    names = {c.name: (c.name if kalibr else f"cam{i}") for i, c in enumerate(cams)}
    for old, new in names.items():
        if old != new:
            mapped.append(f"camera {old!r} is {new!r} (Kalibr's camchain names cameras cam0, cam1, ...)")
    topics = {names[c.name]: _topic(c.tagtopic, bag, f"{c.name}'s tag", mapped) for c in cams}
    tol, max_diff, period = _sync(files, topics, bag, mapped)
    if tol > 0 and len(topics) > 1:  # approximate sync: TagSLAM's frame is at its first camera's stamp
        src["frame_time_camera"] = next(iter(topics))
    rate = 1e9 / period if period else 20.0
    calib = tuple(
        sorted(
            (CameraCalibration(names[c.name], c.camera, T, rate) for c, T in zip(cams, T_b_c)),
            key=lambda k: int(k.name[3:]),
        )
    )  # Kalibr's order: cam0, cam1, ...
    frontend: dict[str, Any] = {"detections": "file"}
    tag_map = tag_map_and_rules(files, rig, mapped, unsupported, src, est, frontend)
    time_rules(files, names, tol, src, mapped)
    _odometry(files, rig, bag, period, odometry, src, est, mapped, unsupported)
    _parameters(files, rig, cams, est, mapped, unsupported, ignored)
    src_out: dict[str, Any] = {
        "calibration": "camchain.yaml",
        "tag_map": "tags.yaml",
        "topics": {"tags": dict(topics), "ground_truth": "", **src.pop("topics", {})},
        "sync_tolerance_ms": tol,
        # TagSLAM fits the corners of its messages as they are, with cameras.yaml: so does the run
        "tag_pixel_offset": 0.0,
        **src,
    }
    mapped.append("corners as the messages give them (TagSLAM fits them so with cameras.yaml): "
                  "source.tag_pixel_offset 0, whichever detector wrote them")
    run: dict[str, Any] = {
        "mode": "tags",
        "cameras": [c.name for c in calib],
        "source": src_out,
        "frontend": frontend,
        "estimator": est,
        "evaluation": {"max_diff_ms": max_diff},
    }
    if swap is not None:
        p, q = se3_to_pos_quat_xyzw(swap.T_map_rig)
        run["output"] = {
            "invert_trajectory": {"position": [float(v) for v in p], "quat_xyzw": [float(v) for v in q]}
        }
    images = {names[c.name]: c.rostopic or topics[names[c.name]] for c in cams}
    return TagslamImport(
        rig.name,
        calib,
        topics,
        images,
        tag_map,
        run,
        tuple(names[u] for u in unknown),
        tuple(mapped),
        tuple(unsupported),
        tuple(ignored),
        swap,
    )


def _comment(lines: list[str] | tuple[str, ...], prefix: str = "# ") -> str:
    return "".join(f"{prefix}{line}\n" for line in lines)


def write_import(result: TagslamImport, out: str | Path, config_dir: str | Path) -> list[Path]:
    """Write ``camchain.yaml``, ``tags.yaml`` and ``run.yaml`` into ``out``; returns their paths."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    origin = f"Imported from TagSLAM's configuration in {Path(config_dir)} by `tagvio import tagslam`."
    camchain = out_dir / "camchain.yaml"
    write_kalibr_camchain(camchain, result.cameras, topics=result.image_topics)
    head = [
        origin,
        f"T_cam_imu is T_cam_<rig body {result.rig_body}> (no IMU: the rig body is the body frame).",
    ]
    if result.swap is not None:
        head.append(
            f"Static cameras: the rig {result.rig_body} moves in the frame of the tagged body "
            f"{result.swap.world_body} (tagvio's world)."
        )
    if result.extrinsics_unknown:
        head.append(
            f"{', '.join(result.extrinsics_unknown)}: no pose in camera_poses.yaml; T_cam_imu is an identity "
            "placeholder, the extrinsics are estimated from scratch (run.yaml: estimator.extrinsics_unknown)."
        )
    write_text_atomic(camchain, _comment(head) + camchain.read_text())
    tags = out_dir / "tags.yaml"
    frame = (
        f"the frame of the moving body {result.swap.world_body} (static cameras: the body is the world)"
        if result.swap is not None
        else "TagSLAM's map frame"
    )
    write_tag_map(
        tags,
        result.tag_map,
        comment=f"{origin}\nT_m_t in {frame}; priors: TagSLAM's "
        "position_noise / rotation_noise of the bodies and tags, propagated.",
    )
    run = out_dir / "run.yaml"
    text = yaml.safe_dump(_plain(result.run), sort_keys=False, default_flow_style=None, width=100)
    notes = [
        origin,
        f"tagvio run BAG --config {run.name} --out RUN; compare RUN/trajectory.tum with "
        f"{result.reference_topic} of TagSLAM's output bag.",
        "",
        "What maps to what:",
    ]
    notes += [f"  - {m}" for m in result.mapped]
    body = _comment(notes)
    if result.unsupported:
        body += "#\n# not supported:\n" + _comment([f"  - {u}" for u in result.unsupported])
    if result.ignored:
        body += "#\n# ignored (no counterpart in tagvio):\n" + _comment([f"  - {u}" for u in result.ignored])
    write_text_atomic(run, body + text)
    return [camchain, tags, run]


def _plain(v: Any) -> Any:
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float):
        return float(v)
    return v
