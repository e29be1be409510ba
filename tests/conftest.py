"""Shared fixtures. Tests that read real data use ``shared_data`` and skip without it."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
KITTI_DAY = SHARED_DATA / "kitti_raw" / "2011_09_26"
KITTI_DRIVE = KITTI_DAY / "2011_09_26_drive_0000_sync"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip("../shared/data is not present (a user's clone has none)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def kitti_day(shared_data: Path) -> Path:
    if not KITTI_DRIVE.is_dir():
        pytest.skip("the shared KITTI drive is not present")
    return KITTI_DAY
