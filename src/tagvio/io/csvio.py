"""CSV helpers shared by the dataset, trajectory and bag readers: parsing with line-numbered errors.

Every error names the file and the 1-based line and says what to do. Floats parse exactly (Python's
correctly rounded conversion) and integers (``t_ns``) never pass through floats. Time-order checks
(:func:`enforce_order`) report duplicated and out-of-order samples and, by an explicit policy, sort or
drop them; the default policy is an error that names the option that fixes it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from tagvio.errors import DatasetError, TagvioError

__all__ = [
    "DISORDER_OPTION",
    "CsvRows",
    "DisorderPolicy",
    "NumericCsv",
    "OrderReport",
    "check_unit_quaternions",
    "enforce_order",
    "parse_float_block",
    "parse_int_column",
    "read_csv_rows",
    "read_numeric_csv",
]

DisorderPolicy = Literal["error", "sort", "drop"]
#: The setting a ``tagvio run`` user changes to sort or drop samples out of time order.
DISORDER_OPTION = "source.on_disorder in the run configuration (--config)"
_POLICIES = ("error", "sort", "drop")


@dataclass(frozen=True)
class CsvRows:
    """The data rows of a text table: fields as stripped strings, with their 1-based line numbers."""

    path: Path
    header: str | None  # the header line without its leading '#', if there was one
    rows: list[list[str]]
    lines: NDArray[np.int64]  # (N,) line number of each row

    def __len__(self) -> int:
        return len(self.rows)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_csv_rows(path: str | os.PathLike[str], *, ncols: int | None = None, min_cols: int | None = None,
                  delimiter: str | None = ",", error: type[TagvioError] = DatasetError,
                  what: str = "", hint: str = "") -> CsvRows:
    """Read a delimited text file into string fields.

    Lines starting with ``#`` and blank lines are skipped (the first ``#`` line before the data is kept
    as the header); a first line whose first field is not a number is taken as a header too.
    ``delimiter=None`` splits on runs of whitespace (TUM, KITTI). Each row must have exactly ``ncols``
    fields, or at least ``min_cols``; otherwise ``error`` names the line (a short last line is
    reported as a truncated file). ``what`` describes the expected columns in messages.
    """
    p = Path(path)
    try:
        f = open(p, encoding="utf-8", newline="")
    except FileNotFoundError:
        raise error(f"{p}: file not found; check the path{'; ' + hint if hint else ''}") from None
    except IsADirectoryError:
        raise error(f"{p}: is a folder, expected a {what or 'CSV'} file") from None
    except OSError as exc:
        raise error(f"{p}: cannot open ({exc})") from None
    header: str | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    bad: tuple[int, int] | None = None
    with f:
        try:
            for lineno, raw in enumerate(f, 1):
                line = raw.strip()
                if lineno == 1:
                    line = line.lstrip("\ufeff")
                if not line:
                    continue
                if line[0] == "#":
                    if not rows and header is None:
                        header = line[1:].strip()
                    continue
                fields = line.split(delimiter)
                if delimiter is not None and (" " in line or "\t" in line):
                    fields = [x.strip() for x in fields]
                if not rows and header is None and not _is_number(fields[0]):
                    header = line
                    continue
                n = len(fields)
                if (ncols is not None and n != ncols) or (min_cols is not None and n < min_cols):
                    if bad is None:
                        bad = (lineno, n)
                    rows.append(fields)
                    lines.append(lineno)
                    continue
                rows.append(fields)
                lines.append(lineno)
        except UnicodeDecodeError as exc:
            raise error(f"{p}: not a text file ({exc}); is it the right file?") from None
    if bad is not None:
        lineno, n = bad
        want = f"{ncols}" if ncols is not None else f"at least {min_cols}"
        last = lineno == lines[-1]
        cause = ("the file looks truncated (last line cut short); delete or repair that line"
                 if last and (ncols is None or n < ncols) else "repair or delete that line")
        desc = f" ({what})" if what else ""
        raise error(f"{p}: line {lineno} has {n} fields, expected {want}{desc}; {cause}")
    return CsvRows(p, header, rows, np.asarray(lines, dtype=np.int64))


def parse_int_column(table: CsvRows, col: int, name: str, *, error: type[TagvioError] = DatasetError
                     ) -> NDArray[np.int64]:
    """Column ``col`` as int64 (exact: never through floats), erroring with the line of a bad value."""
    try:
        return np.array([int(r[col]) for r in table.rows], dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    for r, lineno in zip(table.rows, table.lines):
        try:
            v = int(r[col])
            np.int64(v)
        except (ValueError, OverflowError):
            raise error(f"{table.path}: line {lineno}: {name} {r[col]!r} is not an integer"
                        f"{' of nanoseconds' if 'ns' in name or 'time' in name else ''}; "
                        "repair or delete that line") from None
    raise AssertionError("unreachable")  # pragma: no cover


def parse_float_block(table: CsvRows, start: int, names: Sequence[str], *,
                      error: type[TagvioError] = DatasetError, allow_nonfinite: bool = False
                      ) -> NDArray[np.float64]:
    """Columns ``start .. start + len(names)`` as an (N, k) float64 array.

    Unparsable values and (unless ``allow_nonfinite``) NaN or infinite values raise ``error`` naming
    the line and the column.
    """
    k = len(names)
    stop = start + k
    if not table.rows:
        return np.zeros((0, k))
    try:
        vals = np.array([r[start:stop] for r in table.rows]).astype(np.float64)
    except ValueError:
        for r, lineno in zip(table.rows, table.lines):
            for j in range(start, stop):
                try:
                    float(r[j])
                except ValueError:
                    raise error(f"{table.path}: line {lineno}: column {names[j - start]} value {r[j]!r} "
                                "is not a number; repair or delete that line") from None
        raise
    if vals.shape != (len(table.rows), k):
        raise error(f"{table.path}: rows have fewer than {stop} columns")  # pragma: no cover
    if not allow_nonfinite:
        bad = ~np.isfinite(vals)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise error(f"{table.path}: line {int(table.lines[i])}: column {names[j]} is "
                        f"{table.rows[i][start + j]!r} ({int(bad.any(axis=1).sum())} such rows); "
                        "NaN or infinite samples cannot be used: repair or delete those lines")
    return vals


@dataclass(frozen=True)
class NumericCsv:
    """A CSV of ``t_ns`` (int64) followed by float columns, with the line number of each row."""

    path: Path
    header: str | None
    t_ns: NDArray[np.int64]  # (N,)
    values: NDArray[np.float64]  # (N, k)
    lines: NDArray[np.int64]  # (N,)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])


def read_numeric_csv(path: str | os.PathLike[str], names: Sequence[str], *, extra_ok: bool = False,
                     error: type[TagvioError] = DatasetError, hint: str = "",
                     allow_nonfinite: bool = False, what: str = "") -> NumericCsv:
    """Read ``t_ns, names...`` rows: integer nanoseconds then ``len(names)`` finite floats.

    ``extra_ok`` accepts (and ignores) further columns. Errors name the file and the line; ``what``
    describes the columns in them (default: the names).
    """
    n = 1 + len(names)
    fast = _fast_numeric_csv(Path(path), n, extra_ok)
    if fast is not None and (allow_nonfinite or bool(np.all(np.isfinite(fast[2])))):
        header, t, vals, lines = fast
        return NumericCsv(Path(path), header, t, vals, lines)
    # The slow path parses line by line and names the line at fault.
    what = what or "timestamp [ns], " + ", ".join(names)
    table = read_csv_rows(path, ncols=None if extra_ok else n, min_cols=n if extra_ok else None,
                          error=error, what=what, hint=hint)
    t = parse_int_column(table, 0, "timestamp [ns]", error=error)
    vals = parse_float_block(table, 1, names, error=error, allow_nonfinite=allow_nonfinite)
    return NumericCsv(table.path, table.header, t, vals, table.lines)


_DATA_START = frozenset("0123456789+-")


_Fast = tuple[str | None, NDArray[np.int64], NDArray[np.float64], NDArray[np.int64]]


def _fast_numeric_csv(path: Path, n: int, extra_ok: bool) -> _Fast | None:
    """numpy's C parser for well-formed files (t_ns exact as int64); None means "use the slow path",
    which finds and names whatever is wrong."""
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError):
        return None
    all_lines = text.splitlines()
    header: str | None = None
    data: list[str] = []
    numbers: list[int] = []
    for i, line in enumerate(all_lines, 1):
        if not line:
            continue
        c = line[0]
        if c == "#":
            if header is None and not data:
                header = line[1:].strip()
            continue
        if c not in _DATA_START:
            return None  # leading blanks, a header without '#', a BOM, ...: slow path
        data.append(line)
        numbers.append(i)
    if not data:
        return None
    counts = [line.count(",") for line in data]
    if (min(counts) != n - 1 or max(counts) != n - 1) and not (extra_ok and min(counts) >= n - 1):
        return None
    try:
        t = np.loadtxt(data, delimiter=",", dtype=np.int64, usecols=0, ndmin=1)
        vals = np.loadtxt(data, delimiter=",", dtype=np.float64, usecols=range(1, n), ndmin=2)
    except (ValueError, OverflowError):
        return None
    if vals.shape != (len(data), n - 1) or t.shape != (len(data),):
        return None
    return header, t, vals, np.asarray(numbers, dtype=np.int64)


@dataclass(frozen=True)
class OrderReport:
    """What :func:`enforce_order` found and did for one file or stream."""

    source: str
    n_read: int
    n_kept: int
    n_out_of_order: int  # samples earlier than a sample before them
    n_duplicates: int  # samples whose t_ns (or key) repeats an earlier one
    action: Literal["none", "sorted", "dropped"]

    @property
    def n_dropped(self) -> int:
        return self.n_read - self.n_kept

    @property
    def clean(self) -> bool:
        return self.n_out_of_order == 0 and self.n_duplicates == 0


def enforce_order(t_ns: NDArray[np.int64], lines: NDArray[np.int64] | None, policy: str, source: str,
                  *, allow_equal: bool = False, option: str = DISORDER_OPTION,
                  error: type[TagvioError] = DatasetError) -> tuple[NDArray[np.intp], OrderReport]:
    """Check that ``t_ns`` increases strictly (non-decreasing with ``allow_equal``).

    Returns the indices to keep, in time order, and a report. ``policy``: ``"error"`` raises on the
    first offending sample (naming its line and the setting ``option`` that changes the policy);
    ``"sort"`` sorts stably by time and keeps the first of samples with equal times (unless
    ``allow_equal``); ``"drop"`` keeps file order and drops every sample not later than
    (``allow_equal``: earlier than) all samples kept before it.
    """
    if policy not in _POLICIES:
        raise error(f"{source}: {policy!r} is not a setting of {option} (one of: {', '.join(_POLICIES)})")
    t = np.asarray(t_ns, dtype=np.int64)
    n = int(t.shape[0])
    idx = np.arange(n)
    if n < 2:
        return idx, OrderReport(source, n, n, 0, 0, "none")
    prev_max = np.maximum.accumulate(t)[:-1]
    earlier = t[1:] < prev_max
    n_ooo = int(earlier.sum())
    n_dup = 0 if allow_equal else n - int(np.unique(t).shape[0])
    bad = earlier if allow_equal else t[1:] <= prev_max
    if not bad.any():
        return idx, OrderReport(source, n, n, 0, 0, "none")
    if policy == "error":
        i = int(np.argmax(bad)) + 1
        where = f"line {int(lines[i])}" if lines is not None else f"sample {i}"
        kind = "repeats" if t[i] == t[i - 1] else "is earlier than"
        raise error(
            f"{source}: {where}: timestamp {int(t[i])} {kind} the one before it "
            f"({int(t[i - 1])}); {n_ooo} out-of-order and {n_dup} duplicated timestamps in all. "
            f"Set {option} to 'sort' to sort them (keeping the first of equal timestamps) or to "
            "'drop' to drop every sample that goes back in time"
        )
    if policy == "sort":
        order = np.argsort(t, kind="stable")
        if not allow_equal:
            ts = t[order]
            first = np.concatenate([[True], ts[1:] != ts[:-1]])
            order = order[first]
        return order, OrderReport(source, n, int(order.shape[0]), n_ooo, n_dup, "sorted")
    keep = np.concatenate([[True], ~bad])
    kept = idx[keep]
    return kept, OrderReport(source, n, int(kept.shape[0]), n_ooo, n_dup, "dropped")


#: Largest allowed deviation of a quaternion's norm from 1 in a file (beyond 1e-12 it is normalized).
QUAT_TOLERANCE = 1e-3


def check_unit_quaternions(q: NDArray[np.float64], path: str | os.PathLike[str], lines: NDArray[np.int64],
                           order: str, *, error: type[TagvioError] = DatasetError) -> NDArray[np.float64]:
    """Rows of ``q`` (N, 4) must have unit norm within :data:`QUAT_TOLERANCE`, else ``error`` names the
    line; rows off by more than 1e-12 are normalized (files written with few digits), others are kept
    bit for bit (exact round trips)."""
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: norm inf, an error below
        n = np.linalg.norm(q, axis=1)
    bad = ~(np.abs(n - 1.0) <= QUAT_TOLERANCE)
    if bad.any():
        i = int(np.argmax(bad))
        raise error(f"{path}: line {int(lines[i])}: quaternion ({order}) {q[i].tolist()} has norm "
                    f"{n[i]:.6g}; it must be a unit quaternion (check the column order)")
    fix = np.abs(n - 1.0) > 1e-12
    if fix.any():
        q = q.copy()
        q[fix] /= n[fix, None]
    return q
