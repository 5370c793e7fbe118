"""flock_v1's reward means time to goal: arriving sooner scores higher on a bent map, every step
stays in the documented range, team and per-agent rewards agree on a uniform flock, and a
flock that faces the goal without moving pays clearly more per step than one that flocks there
(SPEC section 5, docs/environment.md "Reward (flock_v1)")."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from flockzoo import task
from flockzoo.baselines import make_policy
from flockzoo.config import FlockConfig
from flockzoo.evaluation import evaluate
from tests.helpers import load_benchmark

CFG = FlockConfig()
LOW, HIGH = task.reward_v1_range(CFG)
SETTINGS = settings(max_examples=150, deadline=None, derandomize=True)


class IdleFirst:
    """`policy`, but every robot commands (0, 0) for the first `idle` steps."""

    def __init__(self, policy, idle: int) -> None:
        self.policy, self.idle, self.calls = policy, idle, 0

    def __call__(self, obs: torch.Tensor, state: object = None) -> torch.Tensor:
        self.calls += 1
        action = self.policy(obs, state)
        return torch.zeros_like(action) if self.calls <= self.idle else action


def episodes(policy, scenario: str = "corridor", max_cycles: int = 1000) -> dict[str, float]:
    """Two n = 9 episodes on the same spawns: the summary of their records."""
    return evaluate(
        policy, n_agents=9, scenario=scenario, episodes=2, seed=2024, max_cycles=max_cycles
    ).summary()


@pytest.mark.parametrize(
    ("label", "fast", "slow"),
    [
        (
            "field follower idling 100 steps",
            make_policy("field", CFG),
            IdleFirst(make_policy("field", CFG), 100),
        ),
        (
            "tuned boids idling 100 steps",
            make_policy("tuned_boids", CFG),
            IdleFirst(make_policy("tuned_boids", CFG), 100),
        ),
    ],
)
def test_arriving_sooner_on_a_bent_map_earns_the_higher_return(label, fast, slow):
    quick, late = episodes(fast), episodes(slow)
    assert quick["success_rate"] == late["success_rate"] == 1.0, label
    assert quick["navigation_time"] + 2.0 < late["navigation_time"], label
    assert quick["return"] > late["return"], label
    # the return reads in seconds: at least minus the time to goal
    assert quick["return"] <= -quick["navigation_time"] + 1e-6


@st.composite
def flock_states(draw, max_robots: int = 12):
    """(alignment (1, n), action (1, n, 2), progress (1, n), contact events (1, n)) with
    alignment, action components and progress in [-1, 1]."""
    n = draw(st.integers(1, max_robots))
    unit = st.floats(-1.0, 1.0, allow_nan=False, width=32)
    values = draw(st.lists(unit, min_size=4 * n, max_size=4 * n))
    events = draw(st.lists(st.booleans(), min_size=n, max_size=n))
    data = torch.tensor(values).reshape(4, n)
    action = data[1:3].T.unsqueeze(0)
    return data[0:1], action, data[3:4], torch.tensor(events).unsqueeze(0)


def cap_error(action: torch.Tensor, config: FlockConfig) -> float:
    """Largest alignment error e = 1 - mean a_i at which eq. 3's capped part reaches R_max - w_v
    for these actions (the alignment term saturates there)."""
    room = config.reward_max - config.reward_speed - config.reward_r0
    room -= config.reward_beta * float(action.norm(dim=-1).mean())
    return config.reward_alpha / room - config.reward_eps


@SETTINGS
@given(state=flock_states(), per_agent=st.booleans())
def test_every_step_lies_in_the_documented_range(state, per_agent):
    config = dataclasses.replace(CFG, per_agent_reward=per_agent)
    reward = task.reward_v1(*state, config)
    assert reward.shape == state[0].shape
    assert bool(((reward >= LOW - 1e-6) & (reward <= HIGH + 1e-6)).all())


@SETTINGS
@given(state=flock_states())
def test_the_best_step_costs_dt_and_needs_full_progress_no_contact_and_alignment(state):
    alignment, action, progress, events = state
    reward = task.reward_v1(alignment, action, progress, events, CFG)
    if float(reward.max()) >= -CFG.dt - 1e-6:
        assert bool((progress >= 1.0 - 1e-6).all())
        assert not bool(events.any())
        assert 1.0 - float(alignment.mean()) <= cap_error(action, CFG) + 1e-5
    # the same flock aligned, driving its full step along the field, touching nothing
    best = task.reward_v1(
        torch.ones_like(alignment), action, torch.ones_like(progress), events & False, CFG
    )
    assert torch.allclose(best, torch.full_like(best, -CFG.dt))


def test_the_worst_step_sits_just_above_the_range_low_end():
    """Backwards, facing away, every robot starting a contact: the range's low end bounds it
    (eq. 3's alignment term alpha / (e + eps) never quite reaches 0, so it is not attained)."""
    n = 5
    worst = task.reward_v1(
        -torch.ones(1, n),
        torch.zeros(1, n, 2),
        -torch.ones(1, n),
        torch.ones(1, n, dtype=bool),
        CFG,
    )
    slack = CFG.dt * CFG.reward_alpha / (2.0 + CFG.reward_eps) / (CFG.reward_max - CFG.reward_r0)
    assert torch.allclose(worst, torch.full_like(worst, LOW + slack))


@SETTINGS
@given(
    n=st.integers(1, 16),
    alignment=st.floats(-1.0, 1.0, width=32),
    action=st.tuples(st.floats(-1.0, 1.0, width=32), st.floats(-1.0, 1.0, width=32)),
    progress=st.floats(-1.0, 1.0, width=32),
    event=st.booleans(),
)
def test_team_and_per_agent_rewards_agree_on_a_uniform_flock(n, alignment, action, progress, event):
    state = (
        torch.full((1, n), alignment),
        torch.tensor(action).expand(1, n, 2),
        torch.full((1, n), progress),
        torch.full((1, n), event),
    )
    team = task.reward_v1(*state, CFG)
    own = task.reward_v1(*state, dataclasses.replace(CFG, per_agent_reward=True))
    assert torch.allclose(team, own, atol=1e-6)
    assert torch.allclose(team, team[:, :1].expand_as(team))


@pytest.mark.parametrize("scenario", ["open", "corridor"])
def test_facing_the_goal_standing_still_pays_clearly_less_than_flocking_there(scenario):
    still = episodes(make_policy("align", CFG), scenario, max_cycles=200)
    flock = episodes(make_policy("tuned_boids", CFG), scenario, max_cycles=200)
    assert still["alignment"] > 0.75  # it turns to face the route (from random headings)
    assert still["distance_travelled"] < 0.25 * flock["distance_travelled"]  # and stays
    margin = 0.25 * CFG.dt  # a quarter of the best step's cost, per step
    assert still["reward"] + margin < flock["reward"]


def test_the_audit_script_runs_a_tiny_audit(tmp_path, capsys, monkeypatch):
    """benchmarks/reward_audit.py end to end on one map, two behaviours, 60 steps; its CSV
    summarizes to the same table."""
    module = load_benchmark("reward_audit", monkeypatch)
    rows = tmp_path / "rows.csv"
    argv = "--maps open --procedural 0 --agents 9 --episodes 2 --max-cycles 60".split()
    argv += ["--behaviours", "tuned_boids", "zero", "--csv", str(rows)]
    assert module.main(argv) == 0
    table = capsys.readouterr().out
    assert "| open | 9 |" in table and "zero" in table
    assert module.main(["--from-csv", str(rows)]) == 0
    assert capsys.readouterr().out == table
