"""The one settings tree: defaults, files, the command line on top, and the errors a user can make."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from camlidar.cli import build_config
from camlidar.config import CalibrateConfig, InitConfig, MatcherConfig, RefineConfig
from camlidar.errors import InputError


def test_a_config_round_trips_through_yaml_and_log_json(tmp_path: Path):
    cfg = CalibrateConfig(n_frames=7, frames="0:20:2", init=InitConfig(n_frames=15, dense_tracks=False),
                          matcher=MatcherConfig(kind="edges"), refine=RefineConfig(n_total=4, pp_prior_sigma_px=None))
    import yaml

    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg.to_dict()))
    assert CalibrateConfig.load(tmp_path / "c.yaml") == cfg
    (tmp_path / "log.json").write_text(json.dumps({"dataset": "x", "config": cfg.to_dict()}))
    assert CalibrateConfig.load(tmp_path / "log.json") == cfg


def test_a_partial_file_keeps_the_other_defaults(tmp_path: Path):
    (tmp_path / "c.yaml").write_text("refine:\n  n_total: 3\nmatcher: {kind: edges}\n")
    cfg = CalibrateConfig.load(tmp_path / "c.yaml")
    assert cfg.refine.n_total == 3 and cfg.matcher.kind == "edges"
    assert cfg.refine.n_intr == RefineConfig().n_intr and cfg.init == InitConfig()


@pytest.mark.parametrize("text, needle", [
    ("refine:\n  n_totl: 3\n", "refine.n_totl"),
    ("refine: {n_total: three}\n", "refine.n_total"),
    ("init: {dense_tracks: 1}\n", "init.dense_tracks"),
    ("matcher: {kind: sift}\n", "sift"),
    ("- 1\n- 2\n", "mapping"),
    ("refine: [\n", "not valid YAML"),
])
def test_a_bad_file_names_itself_and_the_setting(tmp_path: Path, text: str, needle: str):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(InputError) as err:
        CalibrateConfig.load(path)
    assert str(path) in str(err.value) and needle in str(err.value)


def test_command_line_options_go_on_top_of_the_file(tmp_path: Path):
    (tmp_path / "c.yaml").write_text("n_frames: 5\nrefine: {n_total: 3, seed: 4}\n")
    cfg = build_config(tmp_path / "c.yaml", iterations=6, no_pp_prior=True, matcher="edges", verbose=True)
    assert (cfg.n_frames, cfg.refine.n_total, cfg.refine.seed) == (5, 6, 4)
    assert cfg.refine.pp_prior_sigma_px is None and cfg.matcher.kind == "edges" and cfg.init.verbose
    assert build_config() == CalibrateConfig()
