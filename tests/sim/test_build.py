"""Building a map from a scenario is a piece of its own: one way, immutable, adopted by the core."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
import torch

from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.sim.build import build_map


def _build(scenario="corridor", seed=0, version=1, **options):
    config = FlockConfig.from_options({"version": version, **options})
    return build_map(scenario, seed, 9, config, torch.device("cpu"), torch.float32)


@pytest.mark.parametrize("version", [0, 1])
def test_the_core_steps_on_the_map_the_builder_makes(version):
    core = BatchedFlock(num_envs=2, n_agents=9, scenario="corridor", version=version)
    built = _build(version=version)
    assert core.scenario.name == built.scenario.name
    assert core.goal_radius == built.goal_radius and core.map.bounds == built.bounds
    np.testing.assert_array_equal(core.world.segments.numpy(), built.segments)
    torch.testing.assert_close(core.path.segments, built.path.segments, rtol=0, atol=0)
    assert core.map.task_values == built.task_values
    assert core.map.field_values == built.field_values
    assert (built.field is None) == (version == 0) == (not built.field_tensors)


def test_a_built_map_is_read_only_and_a_switch_replaces_it():
    core = BatchedFlock(num_envs=1, n_agents=9, scenario="procedural", scenario_seed=3)
    first = core.map
    with pytest.raises(dataclasses.FrozenInstanceError):
        first.goal_radius = 2.0  # type: ignore[misc]
    core.reset(seed=0, scenario_seed=4)
    assert core.map is not first and (first.seed, core.scenario_seed) == (3, 4)
    assert core.scenario_source == "procedural"


def test_a_pickled_core_rebuilds_its_kernel_views_on_its_own_map():
    core = BatchedFlock(num_envs=1, n_agents=9, scenario="corridor")
    core.reset(seed=0)
    copy = pickle.loads(pickle.dumps(core))
    views = copy._numba_views()
    assert np.shares_memory(views.path_arrays[0], copy.path.segments.numpy())
    assert not np.shares_memory(views.path_arrays[0], core.path.segments.numpy())
    action = torch.zeros((1, 9, 2))
    torch.testing.assert_close(copy.step(action).obs, core.step(action).obs, rtol=0, atol=0)


def test_an_unseeded_scenario_under_drawn_maps_is_refused_before_building():
    with pytest.raises(ValueError, match="is not seeded"):
        _build("corridor", map_seeds="train")
