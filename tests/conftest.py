"""Shared fixtures: the real recordings in ../shared/data (skipped where absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from tagvio.threads import limit_blas_threads


def pytest_configure(config: pytest.Config) -> None:
    """The suite runs as the pipeline does: one BLAS thread per process (tagvio.threads)."""
    limit_blas_threads()

_ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("TAGVIO_SHARED_DATA", _ROOT.parent / "shared" / "data"))


def shared_dataset(name: str) -> Path:
    """Path of a real recording in ../shared/data, or skip the test with the reason."""
    path = SHARED_DATA / name
    if not path.is_dir():
        pytest.skip(f"real recording {name!r} not found at {path} (set TAGVIO_SHARED_DATA)")
    return path


@pytest.fixture
def euroc_micro() -> Path:
    return shared_dataset("euroc_V1_01_micro")


@pytest.fixture
def cam_april_tags() -> Path:
    return shared_dataset("cam_april_tags")


@pytest.fixture
def euroc_frontend_jpg() -> Path:
    return shared_dataset("euroc_V1_01_frontend_jpg")


@pytest.fixture
def euroc_v102_excerpt() -> Path:
    return shared_dataset("euroc_V1_02_imu_gt_excerpt")


@pytest.fixture
def tag_bitmaps() -> Path:
    return shared_dataset("apriltag_tag_bitmaps")
