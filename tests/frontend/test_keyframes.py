"""Keyframe policy decisions and their order."""

from __future__ import annotations

import numpy as np
import pytest

from tagvio.errors import ConfigError
from tagvio.frontend.keyframes import KeyframePolicy

MS = 1_000_000


def test_decisions() -> None:
    pol = KeyframePolicy(
        min_parallax_px=20.0,
        min_tracks=50,
        min_tracked_ratio=0.6,
        max_interval_ns=500 * MS,
        min_interval_ns=40 * MS,
    )
    a = np.zeros((100, 2))
    assert pol.decide(0, None, 0, 0).reason == "first"
    assert pol.decide(30 * MS, 0, 10, 100).reason == "min_interval"
    assert pol.decide(50 * MS, 0, 40, 100).reason == "few_tracks"
    assert pol.decide(50 * MS, 0, 55, 100).reason == "few_tracks"  # below 60 % of 100
    d = pol.decide(50 * MS, 0, 100, 100, a, a + np.array([25.0, 0.0]))
    assert d.is_keyframe and d.reason == "parallax" and d.median_parallax_px == pytest.approx(25.0)
    assert not pol.decide(50 * MS, 0, 100, 100, a, a + np.array([5.0, 0.0])).is_keyframe
    assert pol.decide(500 * MS, 0, 100, 100, a, a + np.array([5.0, 0.0])).reason == "max_interval"


def test_bad_policy() -> None:
    with pytest.raises(ConfigError, match="min_interval_ns <= max_interval_ns"):
        KeyframePolicy(min_interval_ns=10, max_interval_ns=5)
