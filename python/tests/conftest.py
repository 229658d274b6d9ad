"""Where the tests find the reference traces (``../shared/`` beside the checkout, or
``SKILD_SHARED``) and the released skill sets (``models/``)."""

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def shared_dir():
    path = Path(os.environ.get("SKILD_SHARED", REPO_ROOT.parent / "shared"))
    if not (path / "traces").is_dir():
        raise FileNotFoundError(
            f"reference traces not found in {path / 'traces'} (set SKILD_SHARED to the shared folder)"
        )
    return path


@pytest.fixture(scope="session")
def models_dir():
    return REPO_ROOT / "models"
