"""EstimatorConfig: the ranges its settings document (docs/config.md) are the ones it enforces."""

from __future__ import annotations

import dataclasses

import pytest

from tagvio import schema
from tagvio.errors import ConfigError
from tagvio.estimator.config import EstimatorConfig

_RANGED = [k for k in schema.iter_keys(EstimatorConfig())
           if any(k.meta.get(b) is not None for b in ("lo", "hi", "gt"))]


def test_every_number_documents_its_range() -> None:
    numbers = [f.name for f in dataclasses.fields(EstimatorConfig)
               if f.type in ("int", "float", "float | None")]
    assert len(numbers) >= 45
    assert sorted(set(numbers) - {k.dotted for k in _RANGED}) == []


@pytest.mark.parametrize("key", _RANGED, ids=lambda k: k.dotted)
def test_the_documented_range_is_enforced(key: schema.Key) -> None:
    is_int = key.type is int
    step = 1 if is_int else 1e-9
    lo, hi, gt = key.meta.get("lo"), key.meta.get("hi"), key.meta.get("gt")
    inside, outside = [], []
    if lo is not None:
        inside.append(int(lo) if is_int else lo)
        outside.append((int(lo) - 1) if is_int else lo - 1e-6)
    if hi is not None:
        inside.append(int(hi) if is_int else hi)
        outside.append((int(hi) + 1) if is_int else hi + 1e-6)
    if gt is not None:
        inside.append(gt + step if not is_int else int(gt) + 1)
        outside.append(int(gt) if is_int else gt)
    for v in inside:
        EstimatorConfig(**{key.dotted: v})  # accepted
    for v in outside:
        with pytest.raises(ConfigError, match=rf"estimator\.{key.dotted}"):
            EstimatorConfig(**{key.dotted: v})
