"""The order of a trajectory's times: what repeats or goes back, and what to do about it.

``tagvio evaluate --on-disorder`` (and ``read_trajectory(on_disorder=...)``): ``keep`` every pose in
file order as evo does, ``sort`` them, ``drop`` those that go back, or refuse the file (``error``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tagvio.errors import TrajectoryError

__all__ = ["ON_DISORDER", "TimeOrder", "apply_time_order", "time_order"]

#: What to do with poses whose time repeats or goes back (``tagvio evaluate --on-disorder``).
ON_DISORDER: tuple[str, ...] = ("error", "keep", "sort", "drop")
_DISORDER_HELP = ("choose with --on-disorder: keep (every pose in file order, as evo does), sort (by "
                  "time, the first of equal times kept) or drop (every pose not later than all before it)")


@dataclass(frozen=True)
class TimeOrder:
    """What the times of a trajectory held and what was done about them.

    ``n_repeated``: poses whose time equals that of an earlier pose; ``n_backwards``: poses earlier
    than a pose before them (a pose can be both); ``action``: ``"none"`` (times increase strictly),
    ``"kept"``, ``"sorted"`` or ``"dropped"``.
    """

    source: str
    n_read: int
    n_kept: int
    n_repeated: int
    n_backwards: int
    action: str

    @property
    def clean(self) -> bool:
        return self.n_repeated == 0 and self.n_backwards == 0

    def describe(self) -> str:
        """One line for a user ("" when the times were in order)."""
        if self.clean:
            return ""
        found = ", ".join(x for x in (
            f"{self.n_repeated} pose(s) repeat an earlier timestamp" if self.n_repeated else "",
            f"{self.n_backwards} pose(s) go back in time" if self.n_backwards else "") if x)
        if self.action == "kept":
            did = ("kept in file order, as evo keeps them (--on-disorder sort or drop to remove them, "
                   "error to refuse the file)")
        elif self.action == "sorted":
            did = f"sorted by time, {self.n_read - self.n_kept} repeated pose(s) dropped (the first kept)"
        else:
            did = f"{self.n_read - self.n_kept} pose(s) dropped"
        return f"{self.source}: {found}; {did}"


def time_order(t_ns: ArrayLike, source: str = "trajectory") -> TimeOrder:
    """Count the repeated and backward times of ``t_ns`` (nothing is changed: ``action`` "none"
    when they increase strictly, else "kept")."""
    t = np.asarray(t_ns, dtype=np.int64)
    n = int(t.shape[0])
    if n < 2:
        return TimeOrder(source, n, n, 0, 0, "none")
    n_back = int((t[1:] < np.maximum.accumulate(t)[:-1]).sum())
    n_rep = n - int(np.unique(t).shape[0])
    return TimeOrder(source, n, n, n_rep, n_back, "none" if n_rep == 0 and n_back == 0 else "kept")


def apply_time_order(t_ns: NDArray[np.int64], lines: NDArray[np.int64] | None, policy: str,
                     source: str) -> tuple[NDArray[np.intp], TimeOrder]:
    """The indices of the poses to keep under ``policy`` (:data:`ON_DISORDER`) and a report.

    ``"error"`` raises a :class:`TrajectoryError` naming the first offending line (or pose) and the
    CLI option; ``"keep"`` keeps every pose in file order (evo's behaviour); ``"sort"`` sorts stably
    by time keeping the first of equal times; ``"drop"`` keeps file order and drops every pose not
    later than all poses kept before it.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    n = int(t.shape[0])
    found = time_order(t, source)
    idx = np.arange(n)
    if found.clean:
        return idx, found
    if policy == "error":
        bad = t[1:] <= np.maximum.accumulate(t)[:-1]
        i = int(np.argmax(bad)) + 1
        where = f"line {int(lines[i])}" if lines is not None else f"pose {i}"
        kind = "repeats" if t[i] == t[i - 1] else "is not later than"
        raise TrajectoryError(
            f"{source}: {where}: timestamp {int(t[i])} {kind} the one before it ({int(t[i - 1])}); "
            f"{found.n_repeated} repeated and {found.n_backwards} backward timestamps in all; "
            + _DISORDER_HELP
        )
    if policy == "keep":
        return idx, found
    if policy == "sort":
        order = np.argsort(t, kind="stable")
        ts = t[order]
        order = order[np.concatenate([[True], ts[1:] != ts[:-1]])]
        return order, TimeOrder(source, n, int(order.shape[0]), found.n_repeated, found.n_backwards,
                                "sorted")
    if policy != "drop":
        raise TrajectoryError(f"{source}: on_disorder {policy!r} is not one of {list(ON_DISORDER)}")
    keep = np.concatenate([[True], t[1:] > np.maximum.accumulate(t)[:-1]])
    kept = idx[keep]
    return kept, TimeOrder(source, n, int(kept.shape[0]), found.n_repeated, found.n_backwards, "dropped")
