"""The small simulated drives the fault-injection cases copy and break, built once per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from camlidar.sim.drive import simulate_drive


@pytest.fixture(scope="session")
def drive4(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 frames, instant sweeps (~15 s to build): enough for every loader and for a 10 s calibrate
    from its own ground truth (fixtures.faults.FAST_CALIBRATE). Copy it before breaking it."""
    return simulate_drive(tmp_path_factory.mktemp("faults") / "drive4", frames=4, seed=5, progress=False,
                          sweep="instant")
