"""Synthetic trajectory pairs for the evaluation tests (a smooth 3D motion and a perturbed copy)."""

from __future__ import annotations

import importlib
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from numpy.typing import NDArray

from tagvio.geometry.lie import se3_exp, se3_from_rt, so3_exp
from tagvio.io.trajectory import Trajectory, write_trajectory

FloatArray = NDArray[np.float64]


def motion(t_s: FloatArray) -> FloatArray:
    """A smooth 3D motion T_w_b(t) (N, 4, 4): a tilted loop with varying heading, ~1.2 m/s."""
    p = np.stack([3.0 * np.cos(0.4 * t_s), 2.0 * np.sin(0.55 * t_s), 1.0 + 0.3 * np.sin(0.9 * t_s)], axis=1)
    rv = np.stack([0.15 * np.sin(0.7 * t_s), 0.1 * np.cos(0.5 * t_s), 0.4 * t_s], axis=1)
    return se3_from_rt(so3_exp(rv), p)


def from_matrices(t_ns: NDArray[np.int64], T: FloatArray, cov: FloatArray | None = None) -> Trajectory:
    tr = Trajectory.from_matrices(np.asarray(t_ns, dtype=np.int64), T)
    return Trajectory(tr.t_ns, tr.p, tr.q_xyzw, cov) if cov is not None else tr


def make_pair(
    n: int = 400,
    rate_hz: float = 20.0,
    seed: int = 0,
    sigma_p: float = 0.03,
    sigma_r: float = 0.01,
    G: FloatArray | None = None,
    scale: float = 1.0,
    keep_frac: float = 0.8,
    jitter_ms: float = 3.0,
    t0_s: float = 1403715273.0,
) -> tuple[Trajectory, Trajectory]:
    """(estimate, reference): the reference samples :func:`motion` at ``rate_hz``; the estimate
    keeps a random ``keep_frac`` of its poses, with time jitter, pose noise (right perturbation),
    then maps them by ``G`` (4, 4) and scales positions by ``scale``."""
    rng = np.random.default_rng(seed)
    t_ref = np.round((t0_s + np.arange(n) / rate_hz) * 1e9).astype(np.int64)
    T_ref = motion((t_ref - t_ref[0]) * 1e-9)
    keep = np.sort(rng.choice(n, size=round(keep_frac * n), replace=False))
    jitter = np.round(rng.uniform(-jitter_ms, jitter_ms, keep.size) * 1e6).astype(np.int64)
    t_est = t_ref[keep] + jitter
    xi = np.concatenate(
        [rng.normal(0, sigma_r, (keep.size, 3)), rng.normal(0, sigma_p, (keep.size, 3))], axis=1
    )
    T_est = T_ref[keep] @ se3_exp(xi)
    T_est[:, :3, 3] *= scale
    if G is not None:
        T_est = G @ T_est
    return from_matrices(t_est, T_est), from_matrices(t_ref, T_ref)


G_DEFAULT = se3_from_rt(so3_exp(np.array([0.05, -0.1, 1.2])), np.array([2.0, -1.0, 0.5]))


def write_tum(path: Path, traj: Trajectory) -> Path:
    """Write ``traj`` as a TUM file with the library's writer; returns the path."""
    write_trajectory(path, traj, "tum")
    return path


def load_evo(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """evo's Python API as the oracle (the test is skipped where evo is absent). Its first import
    writes ~/.evo/settings.json, so HOME points to a tmp dir meanwhile. (A plain function for a
    fixture in each test module: a conftest.py here would shadow tests/conftest.py for the test
    modules elsewhere that import ``shared_dataset`` from it.)"""
    home = tmp_path_factory.mktemp("evo_home")
    old = os.environ.get("HOME")
    os.environ["HOME"] = str(home)
    try:
        mods = {}
        for name in ("evo.core.sync", "evo.core.metrics", "evo.tools.file_interface", "evo.core.trajectory"):
            try:
                mods[name.rsplit(".", 1)[1]] = importlib.import_module(name)
            except ImportError as exc:
                pytest.skip(f"evo is not importable ({exc}); install the 'test' extra for the oracle tests")
    finally:
        if old is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = old
    return SimpleNamespace(**mods)
