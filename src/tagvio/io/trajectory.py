"""Trajectories: a series of stamped poses T_w_b, and (by the io helper) TUM/EuRoC/KITTI files."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import TrajectoryError
from tagvio.geometry.lie import se3_from_pos_quat_xyzw

__all__ = ["Trajectory"]


@dataclass(frozen=True)
class Trajectory:
    """Stamped poses: ``t_ns`` (N,) int64 strictly increasing, ``p`` (N, 3), ``q_xyzw`` (N, 4).

    The pose at i is T_w_b(t_ns[i]) (frames are the caller's: world and body by default).
    ``cov`` optionally holds (N, 6, 6) pose covariances in GTSAM's tangent order [omega, v].
    """

    t_ns: NDArray[np.int64]
    p: NDArray[np.float64]
    q_xyzw: NDArray[np.float64]
    cov: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        if self.t_ns.ndim != 1 or self.p.shape != (n, 3) or self.q_xyzw.shape != (n, 4):
            raise TrajectoryError(
                f"Trajectory: shapes disagree: t_ns {self.t_ns.shape}, p {self.p.shape}, "
                f"q_xyzw {self.q_xyzw.shape}; expected (N,), (N, 3), (N, 4)"
            )
        if self.cov is not None and self.cov.shape != (n, 6, 6):
            raise TrajectoryError(f"Trajectory: cov has shape {self.cov.shape}, expected ({n}, 6, 6)")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> NDArray[np.float64]:
        """Times in seconds (for plots and text files only)."""
        return self.t_ns.astype(np.float64) * 1e-9

    def matrices(self) -> NDArray[np.float64]:
        """The poses as (N, 4, 4) matrices."""
        return se3_from_pos_quat_xyzw(self.p, self.q_xyzw)

    @classmethod
    def from_matrices(cls, t_ns: NDArray[np.int64], T: NDArray[np.float64]) -> Trajectory:
        from tagvio.geometry.lie import se3_to_pos_quat_xyzw

        p, q = se3_to_pos_quat_xyzw(T)
        return cls(np.asarray(t_ns, dtype=np.int64), p, q)
