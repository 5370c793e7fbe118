"""The reward audit as tests: standing still facing the path never pays like flocking to the
goal (SPEC section 5, docs/environment.md)."""

from __future__ import annotations

import pytest
import torch

from flockzoo import scenarios
from flockzoo.baselines import make_policy
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.evaluation import evaluate

CFG = FlockConfig.defaults(0)  # the flock_v0 audit; flock_v1's is tests/test_reward_v1.py
MARGIN = 0.1 * (CFG.reward_max - CFG.reward_r0)  # SPEC: at least 10 % of R_max - R0 per step


def per_step_reward(policy: str, scenario: str) -> float:
    """Mean per-step team reward before the arrival bonus, n = 9, two 300-step episodes."""
    result = evaluate(
        make_policy(policy, CFG),
        n_agents=9,
        scenario=scenario,
        episodes=2,
        max_cycles=300,
        version=0,
        reward_goal=0.0,
    )
    return result.summary()["reward"]


@pytest.mark.slow
@pytest.mark.parametrize("scenario", scenarios.names())
def test_standing_still_facing_the_path_scores_clearly_below_flocking(scenario):
    align = per_step_reward("align", scenario)
    assert align + MARGIN <= per_step_reward("path", scenario)
    assert align + MARGIN <= per_step_reward("boids", scenario)


def test_align_faces_the_path_and_barely_moves():
    """The audit's adversary does what it says: high alignment, a small fraction of v_max."""
    core = BatchedFlock(num_envs=2, n_agents=9, max_cycles=10**6)
    policy = make_policy("align", core.config)
    obs = core.reset(seed=0)
    for _ in range(400):
        result = core.step(policy(obs, None))
        obs = result.obs
    assert float(result.info["alignment"].min()) > 0.9
    speed = core.world.v.mean() / core.config.max_linear_speed
    assert float(speed) < 0.2
    assert not bool(result.terminated.any())


def test_align_policy_takes_only_its_speed():
    with pytest.raises(TypeError, match="speed"):
        make_policy("align", CFG, gain=1.0)
    with pytest.raises(ValueError, match="align policy speed must be in \\[0, 1\\]"):
        make_policy("align", CFG, speed=2.0)
    obs = torch.zeros((3, CFG.lidar_beams + 4))
    obs[:, -1] = 1.0  # aligned: heading error 0
    action = make_policy("align", CFG, speed=0.0)(obs)
    torch.testing.assert_close(
        action, torch.tensor([[-CFG.cruise_speed / CFG.max_linear_speed, 0.0]] * 3)
    )


def test_evaluation_reports_the_reward_before_the_bonus_and_the_return_with_it():
    """A flock that arrives at step t has return = sum of per-step rewards + R_max (T - t)."""
    kwargs = dict(n_agents=9, scenario="open", episodes=2, max_cycles=600, version=0)
    paid = evaluate(make_policy("path", CFG), **kwargs).records
    plain = evaluate(make_policy("path", CFG), reward_goal=0.0, **kwargs).records
    for a, b in zip(paid, plain, strict=True):
        assert a["success"] == 1.0 and a["steps"] == b["steps"] < 600
        assert a["reward"] == pytest.approx(b["reward"])
        saved = CFG.reward_max * (600 - a["steps"])
        assert a["return"] == pytest.approx(b["reward"] * b["steps"] + saved, rel=1e-6)
