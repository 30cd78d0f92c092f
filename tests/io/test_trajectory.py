"""Trajectory files: TUM, EuRoC CSV and KITTI; exact times, round trips, detection, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tagvio.errors import TrajectoryError
from tagvio.geometry.lie import se3_exp
from tagvio.io.trajectory import (
    Trajectory,
    TrajectoryWriter,
    detect_trajectory_format,
    format_seconds_ns,
    parse_seconds_ns,
    read_trajectory,
    read_trajectory_with_order,
    time_order,
    write_trajectory,
)


def _traj(n: int = 20, seed: int = 0) -> Trajectory:
    rng = np.random.default_rng(seed)
    t = 1403715273262142976 + np.cumsum(rng.integers(1, 10**8, n)).astype(np.int64)
    return Trajectory.from_matrices(t, se3_exp(rng.normal(size=(n, 6)) * 2.0))


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    ("text", "ns"),
    [
        ("1403715273.262142976", 1403715273262142976),
        ("1.5", 1_500_000_000),
        ("-0.5", -500_000_000),
        ("7", 7_000_000_000),
        (".25", 250_000_000),
        ("1e-9", 1),
        ("1.4037e9", 1_403_700_000_000_000_000),
        ("0.0000000015", 2),
        ("0.0000000025", 2),
        ("12.", 12_000_000_000),
    ],
)
def test_seconds_parse_to_exact_ns(text: str, ns: int) -> None:
    assert parse_seconds_ns(text) == ns


def test_seconds_format_inverts_parse() -> None:
    for ns in (0, 1, 999_999_999, 1403715273262142976, -1, -1_500_000_000):
        s = format_seconds_ns(ns)
        assert len(s.split(".")[1]) == 9 and parse_seconds_ns(s) == ns
    for bad in ("abc", "nan", "inf", ""):
        with pytest.raises(ValueError, match="seconds"):
            parse_seconds_ns(bad)


@pytest.mark.parametrize(("fmt", "name"), [("tum", "t.tum"), ("tum", "t.txt"), ("euroc", "t.csv")])
def test_round_trip_is_exact(tmp_path: Path, fmt: str, name: str) -> None:
    src = _traj()
    p = tmp_path / name
    write_trajectory(p, src, fmt)
    assert detect_trajectory_format(p) == fmt
    back = read_trajectory(p)
    assert np.array_equal(back.t_ns, src.t_ns)
    assert np.array_equal(back.p, src.p) and np.array_equal(back.q_xyzw, src.q_xyzw)


def test_kitti_round_trip_and_times(tmp_path: Path) -> None:
    src = _traj(12)
    p = tmp_path / "poses.txt"
    write_trajectory(p, src, "kitti", times_path=tmp_path / "times.txt")
    assert detect_trajectory_format(p) == "kitti"
    synthetic = read_trajectory(p)
    assert synthetic.t_ns.tolist() == [i * 100_000_000 for i in range(12)]  # 10 Hz by index
    assert np.array_equal(synthetic.p, src.p)
    assert np.allclose(synthetic.matrices(), src.matrices(), atol=1e-14)
    timed = read_trajectory(p, "kitti", times=tmp_path / "times.txt")
    assert np.array_equal(timed.t_ns, src.t_ns)
    assert np.array_equal(read_trajectory(p, "kitti", times=src.t_ns).t_ns, src.t_ns)
    assert read_trajectory(p, kitti_rate_hz=4.0).t_ns[1] == 250_000_000
    with pytest.raises(TrajectoryError, match="12 KITTI poses but 3 times"):
        read_trajectory(p, "kitti", times=src.t_ns[:3])


def test_kitti_rejects_non_rotation(tmp_path: Path) -> None:
    p = _write(tmp_path, "k.txt", "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(TrajectoryError, match=r"k\.txt: line 2: the 3x3 block is not a rotation"):
        read_trajectory(p)


def test_real_euroc_ground_truth_as_trajectory(euroc_micro: Path) -> None:
    traj = read_trajectory(euroc_micro / "mav0" / "state_groundtruth_estimate0" / "data.csv")
    assert len(traj) == 2895 and traj.t_ns[0] == 1403715273262142976
    assert np.array_equal(traj.p[0], [0.878895, 2.1834, 0.948427])
    # File order is qw qx qy qz = 0.069433 -0.824237 -0.106942 -0.551702; stored as x, y, z, w.
    q = np.array([-0.824237, -0.106942, -0.551702, 0.069433])
    assert np.allclose(traj.q_xyzw[0], q / np.linalg.norm(q), atol=1e-15)


def test_detection_comments_and_override(tmp_path: Path) -> None:
    p = _write(tmp_path, "est.txt", "# tum\n\n1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n")
    assert detect_trajectory_format(p) == "tum"
    assert read_trajectory(p, "tum").t_ns.tolist() == [1_000_000_000, 2_000_000_000]
    with pytest.raises(TrajectoryError, match=r"line 3 has 8 fields, expected 12"):
        read_trajectory(p, "kitti")
    p = _write(tmp_path, "gt.csv", "timestamp,px,py,pz,qw,qx,qy,qz,vx\n5,0,0,0,1,0,0,0,9\n")
    assert detect_trajectory_format(p) == "euroc" and read_trajectory(p).t_ns.tolist() == [5]
    with pytest.raises(TrajectoryError, match="unknown trajectory format 'g2o'"):
        read_trajectory(p, "g2o")
    odd = _write(tmp_path, "odd.txt", "1 2 3\n")
    with pytest.raises(TrajectoryError) as err:
        read_trajectory(odd)
    assert str(err.value) == (
        f"{odd}: cannot tell the trajectory format: expected TUM (8 space-separated columns), EuRoC CSV "
        "(t[ns], p, q wxyz, comma-separated) or KITTI (12 columns); name it with --format tum|euroc|kitti"
    )


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("1.0 0 0 0 0 0 0 1\n2.0 nan 0 0 0 0 0 1\n", r"line 2: column x is 'nan'"),
        ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0.5 1\n", r"line 2: quaternion \(qx qy qz qw\) .* norm 1\.11803"),
        (
            "1.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n",
            r"line 2: timestamp 1000000000 repeats.*choose with --on-disorder: keep",
        ),
        ("2.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n", r"line 2: timestamp 1000000000 is not later than"),
        ("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0\n", r"line 2 has 7 fields, expected 8.*truncated"),
        ("# only a comment\n", r"no poses in the file"),
        ("1.0 0 0 0 0 0 0 1\n2,0 0 0 0 0 0 0 1\n", r"line 2: time '2,0' is not a time in seconds"),
    ],
)
def test_bad_tum_files_name_the_line(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(TrajectoryError, match=match):
        read_trajectory(_write(tmp_path, "bad.tum", text), "tum")


def test_disorder_options(tmp_path: Path) -> None:
    p = _write(tmp_path, "d.tum", "2.0 2 0 0 0 0 0 1\n1.0 1 0 0 0 0 0 1\n3.0 3 0 0 0 0 0 1\n")
    assert read_trajectory(p, on_disorder="sort").p[:, 0].tolist() == [1.0, 2.0, 3.0]
    assert read_trajectory(p, on_disorder="drop").p[:, 0].tolist() == [2.0, 3.0]
    assert read_trajectory(p, on_disorder="keep").p[:, 0].tolist() == [2.0, 1.0, 3.0]
    with pytest.raises(TrajectoryError) as err:
        read_trajectory(p, on_disorder="shuffle")
    assert str(err.value) == f"{p}: on_disorder 'shuffle' is not one of ['error', 'keep', 'sort', 'drop']"


def test_repeated_timestamps_kept_sorted_dropped_and_counted(tmp_path: Path) -> None:
    # poses 2 and 3 repeat t = 1 s, pose 5 goes back to 0.5 s, pose 6 repeats 2 s
    text = "".join(f"{t} {x} 0 0 0 0 0 1\n" for t, x in
                   [("0.0", 0), ("1.0", 1), ("1.0", 2), ("1.0", 3), ("2.0", 4), ("0.5", 5), ("2.0", 6),
                    ("3.0", 7)])
    p = _write(tmp_path, "rep.tum", text)
    traj, order = read_trajectory_with_order(p, on_disorder="keep")
    assert traj.p[:, 0].tolist() == [0, 1, 2, 3, 4, 5, 6, 7]
    assert (order.n_read, order.n_kept, order.n_repeated, order.n_backwards, order.action) == (
        8, 8, 3, 1, "kept")
    assert order.describe() == (
        f"{p}: 3 pose(s) repeat an earlier timestamp, 1 pose(s) go back in time; kept in file order, as evo "
        "keeps them (--on-disorder sort or drop to remove them, error to refuse the file)")
    traj, order = read_trajectory_with_order(p, on_disorder="sort")
    assert traj.p[:, 0].tolist() == [0, 5, 1, 4, 7] and order.n_kept == 5 and order.action == "sorted"
    assert order.describe().endswith("; sorted by time, 3 repeated pose(s) dropped (the first kept)")
    traj, order = read_trajectory_with_order(p, on_disorder="drop")
    assert traj.p[:, 0].tolist() == [0, 1, 4, 7] and order.describe().endswith("; 4 pose(s) dropped")
    with pytest.raises(TrajectoryError) as err:
        read_trajectory(p)
    assert str(err.value) == (
        f"{p}: line 3: timestamp 1000000000 repeats the one before it (1000000000); 3 repeated and 1 "
        "backward timestamps in all; choose with --on-disorder: keep (every pose in file order, as evo "
        "does), sort (by time, the first of equal times kept) or drop (every pose not later than all "
        "before it)")
    clean, order = read_trajectory_with_order(p, on_disorder="sort")
    assert time_order(clean.t_ns).clean and time_order(clean.t_ns).describe() == ""


def test_writer_flushes_every_line_and_checks_input(tmp_path: Path) -> None:
    p = tmp_path / "run" / "trajectory.tum"
    T = se3_exp(np.array([0.1, 0.2, 0.3, 1.0, 2.0, 3.0]))
    with TrajectoryWriter(p) as w:
        w.append(1_000_000_001, T)
        lines = p.read_text().splitlines()  # readable before close
        assert lines[0].startswith("#") and lines[1].startswith("1.000000001 1.0")
        with pytest.raises(TrajectoryError, match="does not follow the previous pose"):
            w.append(1_000_000_001, T)
        bad = T.copy()
        bad[0, 3] = np.nan
        with pytest.raises(TrajectoryError, match="finite 4x4"):
            w.append(2_000_000_000, bad)
        with pytest.raises(TrajectoryError, match="not unit"):
            w.append_pose(3_000_000_000, [0, 0, 0], [0, 0, 0, 2])
        w.append(4_000_000_000, T)
        assert w.count == 2
    back = read_trajectory(p)
    assert back.t_ns.tolist() == [1_000_000_001, 4_000_000_000]
    assert np.allclose(back.matrices()[0], T, atol=1e-15)
    with pytest.raises(TrajectoryError, match="writer is closed"):
        w.append(5_000_000_000, T)


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=-(2**62), max_value=2**62))
def test_seconds_text_round_trips_any_ns(ns: int) -> None:
    assert parse_seconds_ns(format_seconds_ns(ns)) == ns


@settings(max_examples=30, deadline=None)
@given(
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=64), min_size=3, max_size=3),
    st.integers(min_value=0, max_value=2**62),
)
def test_tum_positions_round_trip_bit_for_bit(
    tmp_path_factory: pytest.TempPathFactory, p: list[float], t_ns: int
) -> None:
    path = tmp_path_factory.mktemp("tum") / "t.tum"
    src = Trajectory(np.array([t_ns]), np.array([p]), np.array([[0.0, 0.0, 0.0, 1.0]]))
    write_trajectory(path, src)
    back = read_trajectory(path)
    assert back.t_ns[0] == t_ns and np.array_equal(back.p, src.p)
