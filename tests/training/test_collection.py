"""The trainer's one-process collector against TorchRL's `Collector`: the same batches, key
for key and bit for bit, and the same generator states, across time limits, goal
terminations at different steps in different worlds, and `reset()`."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector

from flockzoo.batched import FlockStep
from flockzoo.training import TrainConfig, builders
from flockzoo.training.collection import InlineCollector


def _with_early_goals(env) -> None:
    """Make world w's episode end at the goal whenever its step count is 3 + w (mod 5):
    worlds then finish at different steps, between time limits (a deterministic stand-in
    for flocks that arrive at different times)."""
    core = env.core
    step = core.step

    def stepped(action: torch.Tensor) -> FlockStep:
        result = step(action)
        worlds = torch.arange(core.num_envs)
        goal = (core.steps.cpu() - 3 - worlds) % 5 == 0
        return result._replace(terminated=result.terminated | goal.to(result.terminated.device))

    core.step = stepped


def _build(kind: str, config: TrainConfig, early_goals: bool):
    """Env, policy and collector of `kind` ("inline" or "torchrl"), from a fixed seed."""
    torch.manual_seed(0)
    env = builders.make_env(config)
    if early_goals:
        _with_early_goals(env)
    actor = builders.make_actor(config, env.core.obs_dim)
    with torch.no_grad():  # the residual MLP starts at zero: make its output count
        for p in actor.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=torch.Generator().manual_seed(1)))
    noise = builders.make_exploration(config, env)
    policy = builders.exploration_policy(actor, noise)
    frames = config.derived.frames_per_batch
    if kind == "inline":
        collector = InlineCollector(env, policy, frames)
    else:
        collector = Collector(
            env, policy, frames_per_batch=frames, total_frames=-1,
            auto_register_policy_transforms=False,
        )  # fmt: skip
    return env, noise, collector


def _batches(kind: str, config: TrainConfig, early_goals: bool) -> tuple[list, dict]:
    """Six batches, a reset, three more (noise annealing between batches, as the trainer
    does), and the generators' states at the end."""
    env, noise, collector = _build(kind, config, early_goals)
    batches, it = [], iter(collector)
    for i in range(9):
        if i == 6:
            collector.reset()
            it = iter(collector)
        batch = next(it)
        noise.step(batch.numel())
        batches.append(batch)
    collector.shutdown()
    return batches, {"torch": torch.get_rng_state(), "env": env.core.rng_state()}


CASES = [
    pytest.param({}, False, id="shared-team"),
    pytest.param({}, True, id="shared-team-goals"),
    pytest.param({"actor": "paper"}, True, id="paper-actor-reads-state"),
    pytest.param({"actor": "residual", "critic": "decentralized",
                  "env_options": {"per_agent_reward": True}}, True, id="residual-local"),
    pytest.param({"env_options": {"dtype": "float64"}}, True, id="float64-world"),
]  # fmt: skip


@pytest.mark.parametrize(("overrides", "early_goals"), CASES)
def test_inline_collector_matches_torchrl_collector(overrides: dict, early_goals: bool) -> None:
    config = TrainConfig(
        agents=9, num_envs=3, update_every=4, max_cycles=7, noise_sigma=0.3, **overrides
    )
    ours, our_rng = _batches("inline", config, early_goals)
    theirs, their_rng = _batches("torchrl", config, early_goals)
    ends = 0
    for i, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        assert a.batch_size == b.batch_size == (3, 4)
        keys_a = set(a.keys(True, True))
        assert keys_a == set(b.keys(True, True)), f"batch {i}: different keys"
        for key in keys_a:
            x, y = a.get(key), b.get(key)
            assert x.dtype == y.dtype and x.shape == y.shape, f"batch {i}, {key}"
            assert torch.equal(x, y), f"batch {i}: {key} differs"
        ends += int(b["next", "done"].sum())
    assert ends >= 6  # the batches cross episode ends (time limits or goals)
    if early_goals:  # and worlds end at different steps
        assert any(0 < int(b["next", "done"][:, t].sum()) < 3 for b in theirs for t in range(4))
    assert torch.equal(our_rng["torch"], their_rng["torch"])
    assert str(our_rng["env"]) == str(their_rng["env"])


def test_inline_collector_refuses_other_policies() -> None:
    config = TrainConfig(agents=9)
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    with pytest.raises(TypeError, match="AdditiveGaussianModule"):
        InlineCollector(env, actor, config.derived.frames_per_batch)
    policy = builders.exploration_policy(actor, builders.make_exploration(config, env))
    with pytest.raises(ValueError, match="multiple"):
        InlineCollector(builders.make_env(TrainConfig(agents=9, num_envs=2)), policy, 5)
