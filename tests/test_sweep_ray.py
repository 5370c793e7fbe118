"""``sweep(SweepSpec(ray_address=...))`` / ``flockzoo sweep --ray-address``: the cells run as Ray
tasks (one per scenario x n x seed) and the table equals the one-process sweep's."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch

from flockzoo import cli
from flockzoo.evaluation import SweepSpec, sweep

# slow: a local Ray runtime: -m "not slow" deselects them, .ci/run runs them
pytestmark = pytest.mark.slow

torch.set_num_threads(1)

TINY = {"seeds": (0, 1), "episodes": 2, "max_cycles": 20, "progress": False}


def half_speed(config, seed):
    """A factory defined outside flockzoo (here, in the test module)."""
    return lambda obs, state: torch.full((*obs.shape[:-1], 2), 0.5)


def test_ray_sweep_equals_the_local_sweep(local_ray, tmp_path):
    custom = Path(__file__).parents[1] / "examples" / "scenarios" / "custom.geojson"
    # a file is read in the driver, not by workers
    spec = SweepSpec(policies=("random", "boids"), scenarios=("open", str(custom)), agents=(4,),
                     **TINY)  # fmt: skip
    local = sweep(spec, {"half": half_speed})
    # already connected: auto not consulted
    remote = sweep(dataclasses.replace(spec, ray_address="auto"), {"half": half_speed})
    assert local_ray.is_initialized()
    assert (
        remote.to_csv(tmp_path / "r.csv").read_text()
        == local.to_csv(tmp_path / "l.csv").read_text()
    )
    assert (
        remote.seeds_to_csv(tmp_path / "rs.csv").read_text()
        == local.seeds_to_csv(tmp_path / "ls.csv").read_text()
    )
    assert [r["seed"] for r in remote.seed_rows[:2]] == [0, 1]


def test_cli_sweep_ray_address(local_ray, tmp_path):
    argv = ["sweep", "--policies", "zero", "path", "--scenarios", "open", "--agents", "4",
            "--seeds", "0", "1", "--episodes", "1", "--max-cycles", "15", "--no-plots",
            "--no-media"]  # fmt: skip
    assert cli.main([*argv, "--out", str(tmp_path / "ray"), "--ray-address", "auto"]) == 0
    assert cli.main([*argv, "--out", str(tmp_path / "local")]) == 0
    for name in ("table.csv", "seeds.csv"):
        assert (tmp_path / "ray" / name).read_text() == (tmp_path / "local" / name).read_text()
