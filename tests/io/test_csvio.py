"""CSV helpers: exact parsing, line-numbered errors, time-order policies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tagvio.errors import DatasetError, TrajectoryError
from tagvio.io.csvio import (
    check_unit_quaternions,
    enforce_order,
    read_csv_rows,
    read_numeric_csv,
)

NAMES = ("a", "b", "c")


def _write(tmp_path: Path, text: str, name: str = "data.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_floats_and_ns_parse_exactly(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    vals = rng.standard_normal((50, 3)) * 10.0 ** rng.uniform(-12, 12, (50, 3))
    t = 1403715273262142976 + np.arange(50, dtype=np.int64) * 5_000_001
    lines = ["#timestamp [ns],a,b,c"] + [
        f"{ti},{float(v[0])!r},{float(v[1])!r},{float(v[2])!r}" for ti, v in zip(t, vals)
    ]
    csv = read_numeric_csv(_write(tmp_path, "\n".join(lines) + "\n"), NAMES)
    assert csv.t_ns.dtype == np.int64
    assert np.array_equal(csv.t_ns, t)
    assert np.array_equal(csv.values, vals)
    assert csv.header == "timestamp [ns],a,b,c"
    assert csv.lines[0] == 2 and csv.lines[-1] == 51


def test_header_without_hash_blank_lines_and_crlf(tmp_path: Path) -> None:
    p = _write(tmp_path, "timestamp,a,b,c\r\n1,1.5,2,3\r\n\r\n2, 4.0 ,5,6\r\n")
    csv = read_numeric_csv(p, NAMES)
    assert csv.header == "timestamp,a,b,c"
    assert csv.t_ns.tolist() == [1, 2]
    assert csv.values[1].tolist() == [4.0, 5.0, 6.0]
    assert csv.lines.tolist() == [2, 4]


def test_wrong_column_count_names_the_line(tmp_path: Path) -> None:
    p = _write(tmp_path, "#t,a,b,c\n1,1,2,3\n2,1,2\n3,1,2,3\n")
    with pytest.raises(DatasetError, match=r"data\.csv: line 3 has 3 fields, expected 4 .*repair or delete"):
        read_numeric_csv(p, NAMES)


def test_truncated_last_line_is_called_truncated(tmp_path: Path) -> None:
    p = _write(tmp_path, "#t,a,b,c\n1,1,2,3\n2,1,2,3\n3,1.2")
    with pytest.raises(DatasetError, match=r"line 4 has 2 fields, expected 4.*truncated"):
        read_numeric_csv(p, NAMES)


def test_bad_number_and_bad_time(tmp_path: Path) -> None:
    p = _write(tmp_path, "1,1,2,3\n2,1,x2,3\n")
    with pytest.raises(DatasetError, match=r"line 2: column b value 'x2' is not a number"):
        read_numeric_csv(p, NAMES)
    p = _write(tmp_path, "1,1,2,3\n2.5,1,2,3\n", "t.csv")
    with pytest.raises(DatasetError, match=r"t\.csv: line 2: timestamp \[ns\] '2\.5' is not an integer"):
        read_numeric_csv(p, NAMES)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf", "NaN"])
def test_non_finite_values_name_line_and_column(tmp_path: Path, bad: str) -> None:
    p = _write(tmp_path, f"#h\n1,1,2,3\n2,1,2,3\n3,1,2,{bad}\n")
    with pytest.raises(DatasetError, match=rf"line 4: column c is '{bad}' \(1 such rows\)"):
        read_numeric_csv(p, NAMES)


def test_missing_file_and_custom_error_class(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match=r"nope\.csv: file not found"):
        read_numeric_csv(tmp_path / "nope.csv", NAMES)
    with pytest.raises(TrajectoryError, match="is a folder"):
        read_csv_rows(tmp_path, ncols=2, error=TrajectoryError)


def test_whitespace_delimiter(tmp_path: Path) -> None:
    p = _write(tmp_path, "# c\n1.0  2 3\n4\t5 6\n")
    rows = read_csv_rows(p, ncols=3, delimiter=None)
    assert rows.rows == [["1.0", "2", "3"], ["4", "5", "6"]]
    assert rows.lines.tolist() == [2, 3]


T = np.array([10, 20, 20, 15, 30, 40], dtype=np.int64)
LINES = np.arange(2, 8, dtype=np.int64)


def test_order_error_names_line_and_the_option() -> None:
    with pytest.raises(
        DatasetError,
        match=r"f.csv: line 4: timestamp 20 repeats the one before it \(20\); "
        r"1 out-of-order and 1 duplicated .*Set source.on_disorder in the run configuration "
        r"\(--config\) to 'sort'.*'drop'",
    ):
        enforce_order(T, LINES, "error", "f.csv")


def test_order_sort_and_drop() -> None:
    keep, rep = enforce_order(T, LINES, "sort", "f.csv")
    assert T[keep].tolist() == [10, 15, 20, 30, 40]
    assert keep.tolist() == [0, 3, 1, 4, 5]  # stable: the first of the equal times is kept
    assert (rep.n_read, rep.n_kept, rep.n_out_of_order, rep.n_duplicates, rep.action) == (
        6,
        5,
        1,
        1,
        "sorted",
    )
    keep, rep = enforce_order(T, LINES, "drop", "f.csv")
    assert T[keep].tolist() == [10, 20, 30, 40]
    assert rep.n_dropped == 2 and rep.action == "dropped" and not rep.clean


def test_order_allow_equal_and_clean_and_bad_policy() -> None:
    keep, rep = enforce_order(np.array([1, 1, 2, 2, 3]), None, "error", "x", allow_equal=True)
    assert keep.tolist() == [0, 1, 2, 3, 4] and rep.clean
    with pytest.raises(DatasetError, match=r"x: sample 2: timestamp 0 is earlier than"):
        enforce_order(np.array([1, 1, 0]), None, "error", "x", allow_equal=True)
    with pytest.raises(DatasetError, match=r"'fix' is not a setting of"):
        enforce_order(T, LINES, "fix", "x")


def test_unit_quaternions_checked_and_normalized_only_when_needed() -> None:
    exact = np.array([[0.0, 0.0, 0.0, 1.0], [0.5, 0.5, 0.5, 0.5]])
    q = check_unit_quaternions(exact, "f", np.array([1, 2]), "xyzw")
    assert q is exact
    rounded = np.array([[0.707107, 0.0, 0.0, 0.707107]])
    q = check_unit_quaternions(rounded, "f", np.array([1]), "xyzw")
    assert np.linalg.norm(q[0]) == pytest.approx(1.0, abs=1e-15)
    with pytest.raises(DatasetError, match=r"f: line 7: quaternion \(xyzw\) .* norm 2"):
        check_unit_quaternions(np.array([[0.0, 0.0, 0.0, 2.0]]), "f", np.array([7]), "xyzw")


def test_fast_and_line_by_line_parsers_agree(tmp_path: Path) -> None:
    rows = "".join(
        f"{1403715273262142976 + i},{0.1 * i!r},{-1e-300 * i!r},{1e300 / (i + 1)!r}\n" for i in range(30)
    )
    fast = read_numeric_csv(_write(tmp_path, "#h\n" + rows, "fast.csv"), NAMES)
    slow = read_numeric_csv(_write(tmp_path, "h,a,b,c\n" + rows, "slow.csv"), NAMES)  # header without '#'
    assert np.array_equal(fast.t_ns, slow.t_ns) and np.array_equal(fast.values, slow.values)
    assert np.array_equal(fast.lines, slow.lines)
    extra = read_numeric_csv(_write(tmp_path, "#h\n1,2,3,4,5\n2,2,3,4,5\n", "x.csv"), NAMES, extra_ok=True)
    assert extra.values.tolist() == [[2.0, 3.0, 4.0], [2.0, 3.0, 4.0]]
