"""Shared fixtures: a private cache per test session, the real data folder, small meshes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Every test session caches spectra in its own folder, never in the user's."""
    if "HWKS_LAB_TEST_KEEP_CACHE" not in os.environ:
        os.environ["HWKS_LAB_CACHE"] = str(tmp_path_factory.mktemp("hwks_cache"))
    yield


def real_data_dir() -> Path | None:
    env = os.environ.get("HWKS_LAB_REAL_DATA")
    for cand in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "data"]:
        if cand.is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def real_data() -> Path:
    """The real craniofacial data (../shared/data or $HWKS_LAB_REAL_DATA), else skip."""
    d = real_data_dir()
    if d is None:
        pytest.skip("real data not found: set HWKS_LAB_REAL_DATA or place it at ../shared/data")
    return d


def requires_real(*parts):
    """Path under the real data folder, skipping the test when it is absent."""
    d = real_data_dir()
    if d is None or not (d.joinpath(*parts)).exists():
        pytest.skip(f"real data file {'/'.join(parts)} not found (set HWKS_LAB_REAL_DATA)")
    return d.joinpath(*parts)


@pytest.fixture(scope="session")
def rng():
    return np.random.default_rng(12345)
