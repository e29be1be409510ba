"""The SfM's mapping tries side by side (init.mapping.MappingRun.run_tries): the models of one by one."""

from __future__ import annotations

import time

import numpy as np
import pytest

from camlidar.data.drive import open_folder
from camlidar.init.colmap_io import model_poses
from camlidar.init.mapping import MappingRun, MappingTry, map_best_model
from camlidar.init.sfm import _sift_features, _write_sfm_images

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def database(tmp_path_factory):
    """SIFT features and matches of 8 frames of a small simulated drive with turns."""
    from camlidar.sim.drive import camera_preset, simulate_drive

    root = tmp_path_factory.mktemp("tries")
    cam = camera_preset("pinhole").scaled(0.6)
    drive = open_folder(simulate_drive(root / "sim", frames=8, seed=2, camera=cam, lidar="vlp32",
                                       trajectory="turns", progress=False, sweep="instant"))
    images = _write_sfm_images(drive, list(range(8)), 1600, None, root)
    (root / "sift").mkdir()
    _sift_features(root / "sift" / "database.db", images.img_dir, None, 1, 0, time.perf_counter(), False)
    return root / "sift" / "database.db", images


def _run(database, work, at_once):
    db, images = database
    work.mkdir()
    return MappingRun(db, images.img_dir, work, images.small, images.names, 8, 0, at_once=at_once)


def _same_model(a, b, names) -> bool:
    pa, pb = model_poses(a, names), model_poses(b, names)
    return (np.array_equal(next(iter(a.cameras.values())).params, next(iter(b.cameras.values())).params)
            and sorted(pa) == sorted(pb) and all(np.array_equal(pa[k], pb[k]) for k in pa)
            and a.num_points3D() == b.num_points3D())


def test_tries_side_by_side_keep_the_models_of_one_by_one_and_leave_the_database(database, tmp_path):
    db, images = database
    before = db.read_bytes()
    # Here incremental mapping registers 2 of the 8 frames each time (every retry runs) and the
    # fallback's fixed tries all 8: every round of the strategies runs.
    results = {}
    for n in (1, 3):
        run = _run(database, tmp_path / f"at{n}", n)
        best = map_best_model(run, [1.2, 0.6], None, 2, 4)
        results[n] = (run, best)
    (one, best1), (three, best3) = results[1], results[3]
    strip = [{k: v for k, v in a.items() if k != "wall_s"} for a in one.attempts]
    assert [{k: v for k, v in a.items() if k != "wall_s"} for a in three.attempts] == strip
    assert [a["strategy"] for a in one.attempts][:4] == ["incremental"] * 4
    assert any(a["strategy"].startswith("fixed-then-") for a in one.attempts)
    assert best1[0] == best3[0] and best1[1] == best3[1]
    assert _same_model(best1[2], best3[2], images.names)
    assert best1[2].num_reg_images() >= 6
    assert db.read_bytes() == before  # every try wrote its start camera into a copy
    assert not list((tmp_path / "at3").rglob("database.db"))  # the copies are gone


def test_a_round_that_stops_discards_the_tries_run_ahead(database, tmp_path):
    run = _run(database, tmp_path / "stop", 3)
    tries = [MappingTry("incremental", k, 0.6, seed, n_trials=3) for k, seed in enumerate((0, 1, 2))]
    kept = run.run_tries(tries, stop=lambda outcome: True)
    assert len(kept) == 1 and len(run.attempts) == 1 and run.attempts[0]["seed"] == 0
    assert len(run.models) == (0 if kept[0].model is None else 1)
    # The others ran (or were dropped unstarted) and left no database copy behind.
    assert not list((tmp_path / "stop").rglob("database.db"))
    alone = _run(database, tmp_path / "alone", 1)
    first = alone.run_tries(tries[:1])[0]
    assert first.attempt == kept[0].attempt | {"wall_s": first.attempt["wall_s"]}
