"""YAML helpers shared by the calibration, tag-map and dataset readers and writers.

:func:`load_yaml` reads plain YAML and the OpenCV flavour used by EuRoC (a ``%YAML:1.0`` first line
that plain parsers reject, ``!!opencv-matrix`` mappings). The ``field_*`` helpers turn parsed values
into checked numbers and matrices, raising errors that name the file and the field and say what to
write instead. :func:`format_float` writes floats with the shortest representation that reads back
to the same double (``repr``), so every writer round-trips exactly.
"""

from __future__ import annotations

import math
import os
import re
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from tagvio.errors import CalibrationError, TagvioError

__all__ = [
    "EUROC_YAML_HEADER",
    "DuplicateKeyError",
    "check_rigid",
    "field_float",
    "field_float_list",
    "field_int",
    "field_matrix4",
    "field_str",
    "format_float",
    "format_matrix_rows",
    "load_yaml",
    "load_yaml_mapping",
    "require",
    "write_text_atomic",
]

EUROC_YAML_HEADER = "%YAML:1.0"
_OPENCV_DIRECTIVE = re.compile(r"^%YAML[: ]?\s*1\.\d+\s*$")


class DuplicateKeyError(yaml.constructor.ConstructorError):
    """A mapping names one key twice (plain YAML parsers silently keep the last value)."""


class _Loader(yaml.SafeLoader):
    """SafeLoader that also accepts OpenCV's ``!!opencv-matrix`` / ``!!opencv-nd-matrix`` mappings
    and rejects a key repeated within one mapping (naming its two lines)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        if isinstance(node, yaml.MappingNode):
            seen: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue  # '<<' merges are YAML's way of overriding on purpose
                key = self.construct_object(key_node, deep=True)
                try:
                    first = seen.get(key)
                except TypeError:  # an unhashable key: SafeLoader reports it
                    continue
                if first is not None:
                    raise DuplicateKeyError(
                        None, None, f"key {key!r} appears twice in one mapping (first on line {first}); "
                        "remove one of them", key_node.start_mark)
                seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def _opencv_matrix(loader: yaml.SafeLoader, node: yaml.Node) -> dict[Any, Any]:
    if not isinstance(node, yaml.MappingNode):
        raise yaml.constructor.ConstructorError(
            None, None, "!!opencv-matrix must be a mapping with rows, cols, dt, data", node.start_mark
        )
    return dict(loader.construct_mapping(node, deep=True))


for _tag in ("tag:yaml.org,2002:opencv-matrix", "tag:yaml.org,2002:opencv-nd-matrix"):
    _Loader.add_constructor(_tag, _opencv_matrix)


def load_yaml(path: str | os.PathLike[str], *, error: type[TagvioError] = CalibrationError) -> Any:
    """Parse a YAML file (plain, or OpenCV/EuRoC style with a ``%YAML:1.0`` first line).

    Raises ``error`` naming the file (and the line, for syntax errors) when the file is missing or
    does not parse.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a UTF-8 byte order mark (Windows editors) is dropped
    except FileNotFoundError:
        raise error(f"{p}: file not found; check the path") from None
    except IsADirectoryError:
        raise error(f"{p}: is a folder, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: cannot read ({exc})") from None
    lines = text.split("\n", 1)
    if lines and _OPENCV_DIRECTIVE.match(lines[0].strip()):
        # Keep a blank first line so that parser line numbers still match the file.
        text = "\n" + (lines[1] if len(lines) > 1 else "")
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f" line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        if isinstance(exc, DuplicateKeyError):
            raise error(f"{p}:{where}: {exc.problem}") from None
        raise error(f"{p}:{where}: invalid YAML: {exc.problem or exc}; fix the file") from None
    except yaml.YAMLError as exc:
        raise error(f"{p}: invalid YAML: {exc}; fix the file") from None


def load_yaml_mapping(path: str | os.PathLike[str], *, error: type[TagvioError] = CalibrationError
                      ) -> dict[str, Any]:
    """:func:`load_yaml` for files whose top level must be a mapping (all calibration files)."""
    data = load_yaml(path, error=error)
    if not isinstance(data, dict):
        kind = "empty" if data is None else f"a {type(data).__name__}"
        raise error(f"{path}: the file is {kind}; expected a YAML mapping of keys to values")
    return data


def require(d: Mapping[str, Any], key: str, path: str | os.PathLike[str], context: str = "") -> Any:
    """``d[key]``, or a :class:`CalibrationError` naming the file and the missing field."""
    if key not in d or d[key] is None:
        where = f"{context}." if context else ""
        raise CalibrationError(f"{path}: missing field {where}{key}; add it (see docs/formats.md)")
    return d[key]


def field_float(value: Any, path: str | os.PathLike[str], name: str, *, positive: bool = False,
                nonnegative: bool = False) -> float:
    """A finite float from a YAML value (ints accepted), checked for sign if asked."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise CalibrationError(f"{path}: field {name} must be a number, got {value!r}")
    try:
        x = float(value)
    except ValueError:
        raise CalibrationError(f"{path}: field {name} must be a number, got {value!r}") from None
    except OverflowError:  # an integer of hundreds of digits
        raise CalibrationError(f"{path}: field {name} is {str(value)[:20]}... ({len(str(value))} digits); "
                               "it must be a finite number") from None
    if not math.isfinite(x):
        raise CalibrationError(f"{path}: field {name} is {x}; it must be finite")
    if positive and x <= 0.0:
        raise CalibrationError(f"{path}: field {name} must be > 0, got {x!r}")
    if nonnegative and x < 0.0:
        raise CalibrationError(f"{path}: field {name} must be >= 0, got {x!r}")
    return x


def field_int(value: Any, path: str | os.PathLike[str], name: str, *, positive: bool = False) -> int:
    """An integer from a YAML value (a float with an integral value is accepted)."""
    if isinstance(value, bool):
        raise CalibrationError(f"{path}: field {name} must be an integer, got {value!r}")
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if not isinstance(value, int):
        raise CalibrationError(f"{path}: field {name} must be an integer, got {value!r}")
    if positive and value <= 0:
        raise CalibrationError(f"{path}: field {name} must be > 0, got {value}")
    return value


def field_str(value: Any, path: str | os.PathLike[str], name: str) -> str:
    if not isinstance(value, str) or not value:
        raise CalibrationError(f"{path}: field {name} must be a non-empty string, got {value!r}")
    return value


def field_float_list(value: Any, path: str | os.PathLike[str], name: str,
                     lengths: Sequence[int] | None = None) -> tuple[float, ...]:
    """A list of finite floats, optionally of one of the allowed ``lengths``."""
    if not isinstance(value, (list, tuple)):
        raise CalibrationError(f"{path}: field {name} must be a list of numbers, got {value!r}")
    if lengths is not None and len(value) not in lengths:
        want = " or ".join(str(n) for n in lengths)
        raise CalibrationError(f"{path}: field {name} has {len(value)} values, expected {want}")
    return tuple(field_float(v, path, f"{name}[{i}]") for i, v in enumerate(value))


def field_matrix4(value: Any, path: str | os.PathLike[str], name: str, *, rigid: bool = True
                  ) -> NDArray[np.float64]:
    """A 4x4 matrix from EuRoC/OpenCV ``{rows: 4, cols: 4, data: [16]}``, Kalibr's list of 4 rows
    or a flat list of 16 numbers; checked to be a rigid transform unless ``rigid=False``."""
    data: Any = value
    if isinstance(value, dict):
        if "data" not in value:
            raise CalibrationError(f"{path}: field {name} is a mapping without 'data'; expected "
                                   "{rows: 4, cols: 4, data: [16 numbers]}")
        rows, cols = value.get("rows", 4), value.get("cols", 4)
        if rows != 4 or cols != 4:
            raise CalibrationError(f"{path}: field {name} is {rows}x{cols}; expected a 4x4 transform")
        data = value["data"]
    if isinstance(data, (list, tuple)) and len(data) == 4 and all(isinstance(r, (list, tuple)) for r in data):
        if any(len(r) != 4 for r in data):
            raise CalibrationError(f"{path}: field {name} must have 4 rows of 4 numbers")
        flat: list[Any] = [x for r in data for x in r]
    elif isinstance(data, (list, tuple)):
        flat = list(data)
    else:
        raise CalibrationError(f"{path}: field {name} must be a 4x4 matrix, got {value!r}")
    if len(flat) != 16:
        raise CalibrationError(f"{path}: field {name} has {len(flat)} numbers; a 4x4 matrix needs 16")
    T = np.array([field_float(x, path, f"{name}[{i}]") for i, x in enumerate(flat)],
                 dtype=np.float64).reshape(4, 4)
    if rigid:
        check_rigid(T, path, name)
    return T


def check_rigid(T: NDArray[np.float64], path: str | os.PathLike[str], name: str, tol: float = 1e-6) -> None:
    """Raise a :class:`CalibrationError` unless ``T`` (4, 4) is a rigid transform: orthonormal rotation
    with determinant +1 (within ``tol``) and last row exactly ``0 0 0 1``."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise CalibrationError(f"{path}: {name} must be a finite 4x4 matrix")
    if not np.array_equal(T[3], [0.0, 0.0, 0.0, 1.0]):
        raise CalibrationError(f"{path}: {name} last row is {T[3].tolist()}, must be [0, 0, 0, 1]")
    R = T[:3, :3]
    with np.errstate(over="ignore", invalid="ignore"):  # huge entries: not a rotation (err inf or nan)
        err = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if not np.isfinite(err):
        err = float("inf")
    if err > tol:
        raise CalibrationError(
            f"{path}: {name} rotation is not orthonormal (|R^T R - I| = {err:.2g} > {tol:g}); "
            "write the rotation with more digits or re-orthonormalize it"
        )
    det = float(np.linalg.det(R))
    if det < 0.0:
        raise CalibrationError(f"{path}: {name} rotation has determinant {det:.3f} (a reflection); "
                               "it must be +1")


def format_float(x: float) -> str:
    """Shortest text that parses back to the same double; YAML spellings for inf/nan."""
    x = float(x)
    if math.isnan(x):
        return ".nan"
    if math.isinf(x):
        return ".inf" if x > 0 else "-.inf"
    return repr(x)


def format_matrix_rows(T: NDArray[np.float64], indent: str) -> str:
    """A 4x4 matrix as Kalibr writes it: a block list of flow rows, one per line."""
    return "".join(f"{indent}- [{', '.join(format_float(v) for v in row)}]\n" for row in np.asarray(T))


def write_text_atomic(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename (never half a file)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
