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


@pytest.fixture(scope="session")
def tagslam_case(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """A function ``case(n) -> Path``: TagSLAM's test case ``test_<n>`` from
    ``../shared/data/tagslam_test/tests`` as a folder with its configuration files and the bags
    decompressed (``tag_detections.bag``, ``reference.bag``); skips where the data is absent.
    Each case is decompressed once per test session."""
    import bz2
    import shutil

    root = SHARED_DATA / "tagslam_test" / "tests"
    cache = tmp_path_factory.mktemp("tagslam")

    def case(n: int) -> Path:
        src = root / f"test_{n}"
        if not src.is_dir():
            pytest.skip(f"TagSLAM test case test_{n} not found at {src} (set TAGVIO_SHARED_DATA)")
        out = cache / f"test_{n}"
        if not out.is_dir():
            tmp = cache / f".test_{n}.partial"
            tmp.mkdir()
            for f in src.iterdir():
                if f.name.endswith(".bag.bz2"):
                    with bz2.open(f, "rb") as fin, open(tmp / f.name[:-4], "wb") as fout:
                        shutil.copyfileobj(fin, fout, 1 << 20)
                elif f.is_file():
                    shutil.copyfile(f, tmp / f.name)
            tmp.rename(out)
        return out

    return case
