"""The time-order policies (io/time_order.py) on arrays of stamps: indices kept, counts, messages."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import TrajectoryError
from tagvio.io.time_order import apply_time_order, time_order

T = np.array([5, 7, 7, 6, 9, 9, 9, 12], dtype=np.int64)  # 7 repeats, 6 goes back, 9 repeats twice


def test_counts() -> None:
    o = time_order(T, "x")
    assert (o.n_read, o.n_kept, o.n_repeated, o.n_backwards, o.action) == (8, 8, 3, 1, "kept")
    assert time_order(np.array([1, 2, 3])).clean and time_order(np.array([1])).action == "none"


@pytest.mark.parametrize(
    ("policy", "kept", "action"),
    [
        ("keep", [0, 1, 2, 3, 4, 5, 6, 7], "kept"),
        ("sort", [0, 3, 1, 4, 7], "sorted"),
        ("drop", [0, 1, 4, 7], "dropped"),
    ],
)
def test_policies(policy: str, kept: list[int], action: str) -> None:
    idx, o = apply_time_order(T, None, policy, "x")
    assert idx.tolist() == kept and o.n_kept == len(kept) and o.action == action
    assert (o.n_repeated, o.n_backwards) == (3, 1)


def test_error_names_the_pose_or_line() -> None:
    with pytest.raises(TrajectoryError) as err:
        apply_time_order(T, None, "error", "bag.bag:/odom")
    assert str(err.value) == (
        "bag.bag:/odom: pose 2: timestamp 7 repeats the one before it (7); 3 repeated and 1 backward "
        "timestamps in all; choose with --on-disorder: keep (every pose in file order, as evo does), sort "
        "(by time, the first of equal times kept) or drop (every pose not later than all before it)"
    )
    with pytest.raises(
        TrajectoryError, match=r"^f\.tum: line 14: timestamp 6 is not later than the one before"
    ):
        apply_time_order(np.array([5, 7, 6]), np.array([3, 9, 14]), "error", "f.tum")
    with pytest.raises(TrajectoryError, match=r"on_disorder 'later' is not one of"):
        apply_time_order(T, None, "later", "x")
    idx, o = apply_time_order(np.array([1, 2]), None, "error", "x")  # in order: every policy keeps all
    assert idx.tolist() == [0, 1] and o.clean and o.describe() == ""
