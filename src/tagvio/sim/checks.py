"""Checks of a scenario that need its geometry: run by :func:`scenario_from_dict` before rendering."""

from __future__ import annotations

import numpy as np

from tagvio.errors import ScenarioError
from tagvio.sim.build import make_motion
from tagvio.sim.spec import Scenario
from tagvio.sim.world import build_world

__all__ = ["check_scenario"]

_N_TIMES = 120


def check_scenario(scenario: Scenario) -> None:
    """Raise :class:`ScenarioError` if the world is impossible (overlapping tags, tags off their
    plane), the trajectory leaves the room, or a camera sees no surface during the whole run."""
    src = scenario.source
    world = build_world(scenario.world, src)
    if not world.planes:
        raise ScenarioError(f"{src}: world: the world has no surfaces (no room, no boxes); add a room")
    t = np.linspace(0.0, scenario.duration_s, _N_TIMES)
    ms = make_motion(scenario).evaluate(t)
    room = scenario.world.room
    if room is not None:
        lo = np.asarray(room.origin) + 0.05
        hi = lo - 0.1 + np.asarray(room.size)
        out = np.any((ms.p_w_b < lo) | (ms.p_w_b > hi), axis=1)
        if out.any():
            k = int(np.argmax(out))
            raise ScenarioError(
                f"{src}: trajectory: the body leaves the room at t = {t[k]:.2f} s "
                f"(position {np.round(ms.p_w_b[k], 3).tolist()} m, room from {room.origin} "
                f"size {room.size}); shrink the motion or move its centre"
            )
    for cam in scenario.cameras:
        c = cam.camera
        uu, vv = np.meshgrid(np.linspace(0, c.width - 1, 9), np.linspace(0, c.height - 1, 7))
        rays_c = c.unproject(np.stack([uu.ravel(), vv.ravel()], axis=1))
        T_w_c = ms.T_w_b() @ cam.T_b_c
        dirs = np.einsum("nij,kj->nki", T_w_c[:, :3, :3], rays_c).reshape(-1, 3)
        origins = np.repeat(T_w_c[:, :3, 3], rays_c.shape[0], axis=0)
        s, _ = world.intersect(origins, dirs)
        if not np.isfinite(s).any():
            raise ScenarioError(
                f"{src}: cameras: camera {cam.name} sees no surface of the world at any time; "
                f"check its T_b_c, the trajectory's view angles and the room"
            )
