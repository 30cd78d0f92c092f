"""Helpers of the scenario parser: typed field access with errors naming file and key; camera presets."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from tagvio.errors import ScenarioError
from tagvio.geometry.camera import Distortion

__all__ = ["CAMERA_PRESETS", "DISTORTION_NAMES", "FieldReader"]

# EuRoC's VI-Sensor cameras (mav0/cam*/sensor.yaml of the EuRoC MAV datasets).
CAMERA_PRESETS: dict[str, dict[str, Any]] = {
    "euroc_cam0": {
        "resolution": [752, 480],
        "intrinsics": [458.654, 457.296, 367.215, 248.375],
        "distortion_model": "radial-tangential",
        "distortion_coefficients": [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
        "T_b_c": [
            0.0148655429818,
            -0.999880929698,
            0.00414029679422,
            -0.0216401454975,
            0.999557249008,
            0.0149672133247,
            0.025715529948,
            -0.064676986768,
            -0.0257744366974,
            0.00375618835797,
            0.999660727178,
            0.00981073058949,
            0.0,
            0.0,
            0.0,
            1.0,
        ],
    },
    "euroc_cam1": {
        "resolution": [752, 480],
        "intrinsics": [457.587, 456.134, 379.999, 255.238],
        "distortion_model": "radial-tangential",
        "distortion_coefficients": [-0.28368365, 0.07451284, -0.00010473, -3.55590700e-05],
        "T_b_c": [
            0.0125552670891,
            -0.999755099723,
            0.0182237714554,
            -0.0198435579556,
            0.999598781151,
            0.0130119051815,
            0.0251588363115,
            0.0453689425024,
            -0.0253898008918,
            0.0179005838253,
            0.999517347078,
            0.00786212447038,
            0.0,
            0.0,
            0.0,
            1.0,
        ],
    },
}

DISTORTION_NAMES: dict[str, Distortion] = {
    "radial-tangential": "radtan",
    "radtan": "radtan",
    "equidistant": "equidistant",
    "equi": "equidistant",
    "none": "none",
}


def _finite(x: int | float) -> bool:
    """A finite number, also for an integer too large for a float (YAML reads 1000...0 as an int)."""
    try:
        return math.isfinite(x)
    except OverflowError:
        return False


class FieldReader:
    """Where we are in the file, for error messages."""

    def __init__(self, source: str) -> None:
        self.source = source

    def err(self, key: str, msg: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {key}: {msg}")

    def mapping(
        self, d: Any, key: str, allowed: set[str], required: frozenset[str] | set[str] = frozenset()
    ) -> dict[str, Any]:
        if d is None:
            d = {}
        if not isinstance(d, Mapping):
            raise self.err(key, f"expected a mapping, got {type(d).__name__}")
        for k in d:
            if k not in allowed:
                raise self.err(
                    f"{key}.{k}" if key else str(k),
                    f"unknown key {k!r}; allowed here: {', '.join(sorted(allowed))}",
                )
        for k in required:
            if k not in d:
                raise self.err(f"{key}.{k}" if key else k, "missing required key")
        return dict(d)

    def num(
        self,
        d: Mapping[str, Any],
        key: str,
        where: str,
        default: float | None = None,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float:
        v = d.get(key, default)
        path = f"{where}.{key}" if where else key
        if v is None or isinstance(v, bool) or not isinstance(v, int | float) or not _finite(v):
            raise self.err(path, f"expected a finite number, got {v!r}")
        v = float(v)
        if lo is not None and (v < lo or (lo_open and v <= lo)):
            raise self.err(path, f"must be {'>' if lo_open else '>='} {lo:g}, got {v:g}")
        if hi is not None and v > hi:
            raise self.err(path, f"must be <= {hi:g}, got {v:g}")
        return v

    def vec(self, v: Any, path: str, n: int) -> tuple[float, ...]:
        if (
            not isinstance(v, list | tuple)
            or len(v) != n
            or not all(isinstance(x, int | float) and not isinstance(x, bool) and _finite(x) for x in v)
        ):
            raise self.err(path, f"expected a list of {n} numbers, got {v!r}")
        return tuple(float(x) for x in v)

    def vec3(self, v: Any, path: str) -> tuple[float, float, float]:
        x = self.vec(v, path, 3)
        return (x[0], x[1], x[2])

    def vec2(self, v: Any, path: str) -> tuple[float, float]:
        x = self.vec(v, path, 2)
        return (x[0], x[1])

    def boolean(self, d: Mapping[str, Any], key: str, where: str, default: bool) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            raise self.err(f"{where}.{key}", f"expected true or false, got {v!r}")
        return v
