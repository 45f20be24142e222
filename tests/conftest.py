"""Shared fixtures.  Public datasets come from RBENCH_DATA_PATH (``.ci/run`` and the Makefile
set it to the data folder beside the repository).  Without it the tests that need them skip -- except when
RBENCH_REQUIRE_DATA=1 (CI), where a missing folder is a failure."""
import os
from pathlib import Path

import pytest

from rbench.graph import registry


def _require() -> bool:
    return os.environ.get("RBENCH_REQUIRE_DATA") == "1"


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The directory holding MANIFEST.md and the public datasets."""
    for d in registry.data_path_dirs():
        if (d / "MANIFEST.md").is_file():
            return d
    msg = f"no directory with MANIFEST.md in {registry.DATA_PATH_ENV}={os.environ.get(registry.DATA_PATH_ENV)!r}"
    if _require():
        pytest.fail(msg)
    pytest.skip(msg)


@pytest.fixture(scope="session")
def gtsam_data() -> Path:
    d = registry.gtsam_data_dir()
    if d is None:
        pytest.fail("the gtsam wheel's Data folder is missing (gtsam is a core dependency)")
    return d
