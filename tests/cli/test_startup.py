"""Start-up of the ``tagvio`` command: building its parser loads none of the heavy libraries
(gtsam, OpenCV, matplotlib, scipy.stats); each sub-command imports them when it runs."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("gtsam", "cv2", "matplotlib", "scipy.stats", "rosbags")


def _loaded_after(code: str) -> list[str]:
    probe = f"import sys\n{code}\nprint(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return [m for m in out.stdout.strip().split(",") if m]


def test_parser_of_every_command_loads_no_heavy_library() -> None:
    assert _loaded_after("from tagvio.cli.main import build_parser\nbuild_parser().format_help()") == []


def test_package_imports_are_lazy_until_a_name_is_used() -> None:
    assert _loaded_after("import tagvio.estimator, tagvio.pipeline, tagvio.evaluation") == []
    assert "gtsam" in _loaded_after("import tagvio.estimator\ntagvio.estimator.MovingHorizonEstimator")


def test_lazy_package_names_what_it_lacks() -> None:
    import tagvio.estimator

    with pytest.raises(AttributeError, match=r"module 'tagvio\.estimator' has no attribute 'Nothing'"):
        tagvio.estimator.Nothing  # noqa: B018
    assert set(tagvio.estimator.__all__) <= set(dir(tagvio.estimator))
