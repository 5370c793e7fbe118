"""benchmarks/ablations.py and benchmarks/rescore_pretrained.py without training or scoring:
the gains actor starts as boids and learns only bounded gains, the field-blind networks never
see the heading error, the paired differences are what they say, and each shipped policy is
scored on the tasks it can act in."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flockzoo.baselines.boids import BoidsParams, boids
from flockzoo.baselines.perception import Sensing
from flockzoo.task import ObservationLayout
from tests.helpers import load_benchmark

pytest.importorskip("tensordict", reason="the train extra")

ROOT = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture
def ablations(monkeypatch):
    return load_benchmark("ablations", monkeypatch)


@pytest.fixture
def rescore(monkeypatch):
    pytest.importorskip("rliable", reason="the bench-stats extra")
    return load_benchmark("rescore_pretrained", monkeypatch)


def observations(seed: int, shape: tuple[int, ...], sensing: Sensing) -> torch.Tensor:
    """Plausible observations: ranges in the sensor's span, a unit heading error."""
    g = torch.Generator().manual_seed(seed)
    layout = sensing.layout
    obs = torch.rand(*shape, layout.size, generator=g)
    low = sensing.range_min / sensing.range_max
    obs[..., layout.lidar] = low + (1 - low) * obs[..., layout.lidar]
    angle = 2 * torch.pi * torch.rand(*shape, generator=g)
    obs[..., layout.heading_error_sin] = angle.sin().unsqueeze(-1)
    obs[..., layout.heading_error_cos] = angle.cos().unsqueeze(-1)
    return obs


def _load_once():
    spec = importlib.util.spec_from_file_location("ablations_once", ROOT / "ablations.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


GAINS_MODULE = _load_once()


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), robots=st.integers(1, 12))
def test_untrained_gains_actor_is_boids_at_its_defaults(seed, robots):
    module = GAINS_MODULE
    sensing = Sensing()
    obs = observations(seed, (2, robots), sensing)
    net = module.GainsBoidsNet(sensing.layout.size, (16, 16), sensing=sensing)
    expected = boids(obs, sensing, BoidsParams())
    assert torch.equal(net(obs), expected)


def test_gains_stay_within_their_span_and_take_the_gradient(ablations):
    sensing = Sensing()
    net = ablations.GainsBoidsNet(sensing.layout.size, (16, 16), span=2.0, sensing=sensing)
    torch.manual_seed(0)
    for p in net.mlp.parameters():
        torch.nn.init.normal_(p, std=10.0)  # saturate the tanh both ways
    obs = observations(1, (64,), sensing)
    with torch.no_grad():
        ratio = net.gains(obs) / net.base_gains
    assert float(ratio.min()) >= 0.5 - 1e-6 and float(ratio.max()) <= 2.0 + 1e-6
    assert float(ratio.min()) < 0.6 and float(ratio.max()) > 1.9
    torch.manual_seed(0)
    fresh = ablations.GainsBoidsNet(sensing.layout.size, (16, 16), sensing=sensing)
    fresh(observations(2, (9,), sensing)).sum().backward()
    last = fresh.mlp[-2]
    assert last.weight.grad is not None and float(last.weight.grad.abs().sum()) > 0


def test_field_blind_networks_never_see_the_heading_error(ablations):
    from tensordict.nn import TensorDictModule

    from flockzoo.models import ACTION_KEY, OBS_KEY

    layout = ObservationLayout(36, False)
    seen: list[torch.Tensor] = []

    class Spy(torch.nn.Module):
        def forward(self, state, obs, action):
            seen.append(obs)
            return obs.sum(-1, keepdim=True) + state.sum() * 0 + action.sum() * 0

    module = TensorDictModule(Spy(), in_keys=["state", OBS_KEY, ACTION_KEY], out_keys=["q"])
    blind = ablations.field_blind(module, layout)
    obs = torch.rand(4, 9, layout.size) + 0.5
    state, action = torch.rand(4, 3, 3, 3), torch.rand(4, 9, 2)
    blind.module(state, obs, action)
    got = seen[-1]
    hidden = [layout.heading_error_sin.start, layout.heading_error_cos.start]
    assert torch.all(got[..., hidden] == 0)
    kept = [i for i in range(layout.size) if i not in hidden]
    assert torch.equal(got[..., kept], obs[..., kept])
    assert torch.all(obs[..., hidden] > 0)  # the caller's tensor is untouched


def test_paired_difference_and_its_interval(rescore):
    from flockzoo.bench import paired_difference

    rng = np.random.default_rng(3)
    reference = {"a": rng.uniform(0.7, 0.9, 16), "b": rng.uniform(0.5, 0.6, 16)}
    better = {t: s + 0.05 for t, s in reference.items()}
    mean, low, high = paired_difference(better, reference)
    assert mean == pytest.approx(0.05) and low == pytest.approx(0.05)
    assert high == pytest.approx(0.05)
    noisy = {t: s + rng.normal(0, 0.1, s.size) for t, s in reference.items()}
    mean, low, high = paired_difference(noisy, reference)
    assert low < mean < high
    with pytest.raises(ValueError, match="tasks differ"):
        paired_difference({"a": [0.5]}, {"b": [0.5]})
    assert "below boids" in rescore.verdict({"boids": [-0.1, -0.2, -0.05]})
    assert "level with field" in rescore.verdict({"field": [0.01, -0.02, 0.04]})


def test_each_shipped_policy_is_scored_where_it_can_act(rescore):
    from flockzoo import pretrained
    from flockzoo.bench.tasks import get_task, task_names

    for name in pretrained.names():
        tasks = rescore.tasks_for(name)
        card = pretrained.card(name)
        if card["actor"]["type"] == "paper":
            n = int(card["env"]["agents"])
            assert tasks and all(get_task(t).n_agents == n for t in tasks)
        else:
            assert tasks == task_names()


def test_a_cached_run_of_another_recipe_is_refused_not_read_back(ablations, tmp_path):
    from flockzoo.training.config import TrainConfig

    config = TrainConfig(agents=9, epochs=4, algorithm="td3", lr_actor=1e-4)
    same = {"algorithm": "td3", "lr_actor": 0.0001, "critic": "centralized", "epochs": 4}
    ablations.check_same_recipe(same, config, tmp_path)  # the same recipe: read back
    with pytest.raises(SystemExit, match=r"algorithm='ddpg' \(wanted 'td3'\)"):
        ablations.check_same_recipe({**same, "algorithm": "ddpg"}, config, tmp_path)


def test_run_names_keep_the_default_recipe_s_folders_and_name_every_other(ablations):
    default = ablations.DEFAULT
    assert ablations.run_name("gains", "bends", default.algorithm, default.lr_actor) == "gains"
    assert ablations.run_name("team", "u-turn", "ddpg", 3e-4) == "team-u-turn-ddpg-lr0.0003"


def test_a_route_filtered_task_is_refused_as_the_training_task(ablations):
    with pytest.raises(SystemExit, match="--score-on u-turn"):
        ablations.main(["--variant", "default", "--task", "u-turn"])
