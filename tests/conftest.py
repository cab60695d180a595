"""Shared pytest fixtures for the whole suite."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
REALDATA_DIR = REPO_ROOT.parent / "shared" / "realdata"


@pytest.fixture(scope="session")
def realdata() -> Path:
    """Path to the real sensor recordings (`<repo>/../shared/realdata`); skips when absent."""
    if not REALDATA_DIR.is_dir():
        pytest.skip(f"real sensor recordings not available at {REALDATA_DIR}")
    return REALDATA_DIR
