"""Static cameras watching a moving tagged body (part of :mod:`tagvio.interop.tagslam`).

TagSLAM estimates the pose of a moving tagged body (a cube, a board) seen by cameras that stand
still. That is tagvio's problem with the roles swapped: the tagged body is the world (its tags'
poses in it are known up to their noise, or estimated), and the static camera rig moves relative
to it, its cameras' poses to each other (``camera_poses.yaml``) being the rig's extrinsics.
tagvio estimates T_obj_rig(t); the run writes the body's pose in TagSLAM's map,
T_map_obj(t) = T_map_rig inv(T_obj_rig(t)) (``output.invert_trajectory`` = T_map_rig, the static
rig's pose), comparable to TagSLAM's ``/tagslam/odom/body_<obj>``.

:func:`swap_roles` rewrites what TagSLAM's files say into that view: the tagged body becomes a
static body at the identity (the world), the camera rig a moving body (with the tagged body's
``fake_odom_*`` noise as its motion model: the same relative motion), every other static body
moving (its tags are ignored: they move in the body's frame).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import ConfigError
from tagvio.interop.tagslam_files import TagslamBody, TagslamFiles, TagslamPose

__all__ = ["RoleSwap", "swap_roles"]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RoleSwap:
    """``world_body``: the moving tagged body that is tagvio's world; ``rig_body``: the static
    camera body tagvio moves; ``T_map_rig``: its pose in TagSLAM's map (the identity where
    ``tagslam.yaml`` gives it none: the trajectory is then in the rig's frame)."""

    world_body: str
    rig_body: str
    T_map_rig: FloatArray
    rig_has_pose: bool


def _camera_body(files: TagslamFiles) -> str:
    counts: dict[str, int] = {}
    for c in files.cameras:
        counts[c.rig_body] = counts.get(c.rig_body, 0) + 1
    return max(counts, key=lambda n: counts[n])


def swap_roles(
    files: TagslamFiles, mapped: list[str], unsupported: list[str]
) -> tuple[TagslamFiles, RoleSwap] | None:
    """The files as tagvio runs them where every camera is on a static body and a moving body
    carries tags (None otherwise: nothing to swap). Raises where no moving body has tags."""
    if any(not files.body(c.rig_body).is_static for c in files.cameras):  # type: ignore[union-attr]
        return None
    rig_name = _camera_body(files)
    moving = [b for b in files.bodies if not b.is_static]
    default = files.body(files.default_body) if files.default_body else None
    tagged = [b for b in moving if b.tags or (default is not None and b.name == default.name)]
    if not tagged:
        watched = f" watching the moving bodies {', '.join(b.name for b in moving)}" if moving else ""
        raise ConfigError(
            f"{files.folder / 'cameras.yaml'}: every camera is on a static body ({rig_name}){watched}, "
            "and no moving body has tags (nor is the default_body): nothing moves that tagvio could "
            "estimate; give the moving body its tags in tagslam.yaml"
        )
    # the moving default body (tags listed nowhere join it) or the one with the most tags
    tagged.sort(key=lambda b: (default is None or b.name != default.name, -len(b.tags)))
    obj = tagged[0]
    rig = files.body(rig_name)
    assert rig is not None
    T_map_rig = rig.pose.T if rig.pose is not None else np.eye(4)
    bodies: list[TagslamBody] = []
    for b in files.bodies:
        if b.name == obj.name:
            bodies.append(
                replace(
                    b,
                    is_static=True,
                    pose=TagslamPose(np.eye(4), None),
                    odom_topic="",
                    fake_odom_translation_noise=-1.0,
                    fake_odom_rotation_noise=-1.0,
                )
            )
        elif b.name == rig_name:
            bodies.append(
                replace(
                    b,
                    is_static=False,
                    pose=None,
                    fake_odom_translation_noise=obj.fake_odom_translation_noise,
                    fake_odom_rotation_noise=obj.fake_odom_rotation_noise,
                )
            )
        elif b.is_static:
            if b.tags:
                unsupported.append(
                    f"tags of the static body {b.name!r}: with static cameras tagvio's world is the "
                    f"moving body {obj.name!r}, in which they move; they are ignored (source.ignore_tags)"
                )
            bodies.append(replace(b, is_static=False, pose=None))
        else:
            bodies.append(b)  # another moving body: tag_map_and_rules reports it
    if obj.odom_topic:
        unsupported.append(
            f"bodies.{obj.name}.odom_topic: odometry of the moving body seen by static cameras "
            "(tagvio's odometry factors are of the camera rig)"
        )
    if rig.pose is not None and rig.pose.cov is not None and np.any(np.diag(rig.pose.cov) > 1e-8):
        unsupported.append(
            f"bodies.{rig_name}.pose noise: the static rig's pose in the map is taken as exact "
            "(output.invert_trajectory); its noise does not enter the estimate"
        )
    mapped.append(
        f"static cameras ({', '.join(c.name for c in files.cameras if c.rig_body == rig_name)} on "
        f"{rig_name!r}) watching the moving body {obj.name!r}: roles swapped, {obj.name!r} is tagvio's "
        f"world and the rig {rig_name!r} moves in it (its camera poses are the extrinsics); the run "
        f"writes T_map_{obj.name}(t) = T_map_{rig_name} inv(T_{obj.name}_{rig_name}(t)) "
        f"(output.invert_trajectory = T_map_{rig_name}"
        + ("" if rig.pose is not None else f": none in tagslam.yaml, identity: in {rig_name!r}'s frame")
        + f"), comparable to /tagslam/odom/body_{obj.name}"
    )
    if obj.fake_odom_translation_noise > 0 and obj.fake_odom_rotation_noise > 0:
        mapped.append(
            f"fake odometry of {obj.name!r} is the motion model of {rig_name!r} relative to it "
            "(the same relative motion; its translation noise is taken at the rig instead of the body)"
        )
    swapped = replace(files, bodies=tuple(bodies))
    return swapped, RoleSwap(obj.name, rig_name, T_map_rig, rig.pose is not None)
