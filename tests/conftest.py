"""Shared fixtures. Real data (HumanML3D sample clips, BVH mocap) is found through
``SCENEADAPT_SHARED_DATA`` (default: ``../shared/data`` beside the checkout); tests that need it
skip with a clear reason when it is absent (a user's fresh clone)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

# Dataset caches (indexes, statistics, TRUMANS clips, SDF grids) go to a folder of this test run,
# never to the user's ~/.cache/sceneadapt (the policy: sceneadapt.io.cache_dir_for).
os.environ["SCENEADAPT_CACHE"] = tempfile.mkdtemp(prefix="sceneadapt-test-cache-")

REPO = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    return Path(os.environ.get("SCENEADAPT_SHARED_DATA", REPO.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def shared_data() -> Path:
    d = shared_data_dir()
    if not (d / "humanml3d_sample").is_dir():
        pytest.skip(f"real sample data not found at {d} (set SCENEADAPT_SHARED_DATA to its folder)")
    return d


@pytest.fixture(scope="session")
def hml_sample(shared_data: Path) -> Path:
    return shared_data / "humanml3d_sample"


@pytest.fixture(scope="session")
def bvh_dir(shared_data: Path) -> Path:
    d = shared_data / "bvh"
    if not d.is_dir():
        pytest.skip(f"BVH samples not found at {d}")
    return d


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory) -> Path:
    """The embedded world at its test size (HumanML3D + TRUMANS layouts), written once per test run."""
    from sceneadapt.datamodules.synthetic import write_world

    root = tmp_path_factory.mktemp("world")
    write_world(root, seed=0, size="tiny")
    return root
