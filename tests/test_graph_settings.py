"""EstimatorSettings as frozen groups: flat names, grouped tables, validation per group."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from swarm_fg.core.errors import ConfigError
from swarm_fg.graph.settings import (GROUPS, EstimatorSettings, ISAM2Settings, NoiseSettings, flatten_groups)


def test_flat_names_and_groups_agree() -> None:
    s = EstimatorSettings()
    flat = s.to_flat()
    assert len(flat) == len(EstimatorSettings.flat_names()) == sum(len(dataclasses.fields(c)) for c in GROUPS.values())
    assert flat["association"] == s.association.mode == "given"
    assert EstimatorSettings(**flat) == s
    changed = EstimatorSettings(fixed_lag_s=3.0, sigma_range_m=0.1, association="gated")
    assert changed.isam2.fixed_lag_s == 3.0 and changed.noise.sigma_range_m == 0.1 and changed.association.mode == "gated"
    assert changed == EstimatorSettings(isam2=ISAM2Settings(fixed_lag_s=3.0), noise=NoiseSettings(sigma_range_m=0.1),
                                        association="gated")
    assert dataclasses.replace(changed, huber_k=2.0).noise == NoiseSettings(sigma_range_m=0.1, huber_k=2.0)


def test_groups_are_frozen_and_validated() -> None:
    s = EstimatorSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.noise.huber_k = 2.0  # type: ignore[misc]
    with pytest.raises(ConfigError, match="robust must be one of"):
        NoiseSettings(robust="welsch")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="association must be one of"):
        EstimatorSettings(association="guess")
    with pytest.raises(ConfigError, match="fixed_lag_s must be at least two keyframe intervals"):
        EstimatorSettings(fixed_lag_s=3.0, keyframe_interval_s=2.0)
    with pytest.raises(ConfigError, match="unknown estimator settings"):
        EstimatorSettings(no_such_setting=1)


def test_grouped_tables_flatten() -> None:
    assert flatten_groups({"noise": {"huber_k": 2.0}, "association": {"mode": "gated"}, "fixed_lag_s": 3.0}) == {
        "huber_k": 2.0, "association": "gated", "fixed_lag_s": 3.0}
    with pytest.raises(ConfigError, match="noise.fixed_lag_s"):
        flatten_groups({"noise": {"fixed_lag_s": 3.0}})
    assert EstimatorSettings().with_overrides(noise={"huber_k": 2.0}).noise.huber_k == 2.0


def test_settings_file_takes_flat_and_grouped_tables(tmp_path: Path) -> None:
    import argparse

    from swarm_fg.cli.batch import estimator_settings

    flat = tmp_path / "flat.toml"
    flat.write_text("[estimator]\nsigma_range_m = 0.1\nfixed_lag_s = 4.0\n")
    grouped = tmp_path / "grouped.toml"
    grouped.write_text("[estimator.noise]\nsigma_range_m = 0.1\n[estimator.isam2]\nfixed_lag_s = 4.0\n")
    a = estimator_settings(argparse.Namespace(settings=str(flat)))
    b = estimator_settings(argparse.Namespace(settings=str(grouped)))
    assert a == b and a.noise.sigma_range_m == 0.1 and a.isam2.fixed_lag_s == 4.0


def test_graph_does_not_import_solvers() -> None:
    root = Path(__file__).resolve().parents[1] / "swarm_fg" / "graph"
    for path in root.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                mod = ("." * node.level) + (node.module or "")
                assert "solvers" not in mod, f"{path.name} imports {mod}"
            elif isinstance(node, ast.Import):
                assert not any("solvers" in a.name for a in node.names), path.name


def test_the_association_mode_is_overridden_by_its_flat_name_keeping_the_group():
    from swarm_fg.graph.settings import EstimatorSettings

    s = EstimatorSettings().with_overrides(association_gate_chi2=10.0).with_overrides(association="gated")
    assert s.association.mode == "gated" and s.association.association_gate_chi2 == 10.0
    assert s.with_overrides(association="max_mixture").association.mode == "max_mixture"
