"""n-step returns: each transition's reward is the discounted sum over its window, the window
stops at an episode's end, and a run with n-step transitions trains and resumes exactly."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

pytest.importorskip("torchrl")

from tensordict import TensorDict

from flockzoo.training import TrainConfig, train
from flockzoo.training.nstep import NStepReturns
from tests.training.interrupt import comparable, train_until_killed
from tests.training.tiny import tiny

KEY = ("next", "reward")


def steps(rewards: torch.Tensor, done: torch.Tensor, terminated: torch.Tensor,
          start: int = 0) -> TensorDict:  # fmt: skip
    """(B, T) steps whose observation is the global step index (so windows can be read)."""
    b, t = rewards.shape
    index = (torch.arange(start, start + t, dtype=torch.float32)).expand(b, t)
    return TensorDict(
        {
            "obs": index.unsqueeze(-1).clone(),
            "next": {
                "obs": (index + 1).unsqueeze(-1).clone(),
                "reward": rewards.unsqueeze(-1).clone(),
                "done": done.unsqueeze(-1).clone(),
                "terminated": terminated.unsqueeze(-1).clone(),
            },
        },
        batch_size=[b, t],
    )


def reference(rewards, done, terminated, n, gamma):
    """The n-step transitions of one world's whole sequence, written out step by step."""
    out = []
    length = len(rewards)
    for t in range(length):
        total, m = 0.0, 0
        for k in range(n):
            if t + k >= length:
                break
            total += gamma**k * float(rewards[t + k])
            m += 1
            if done[t + k]:
                break
        last = t + m - 1
        out.append((t, total, gamma**m, last + 1, bool(terminated[last])))
    return out


def test_a_window_stops_at_a_termination_and_bootstraps_after_a_truncation():
    rewards = torch.tensor([[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    done = torch.tensor([[False, True, False, False, True, False]])
    terminated = torch.tensor([[False, True, False, False, False, False]])  # step 4: truncated
    returns = NStepReturns(3, 0.5, KEY)
    out = returns.push(steps(rewards, done, terminated))
    tail = returns.flush()
    assert tail is not None
    got = torch.cat((out["next", "reward"][0, :, 0], tail["next", "reward"][0, :, 0]))
    # t=0: 1 + 0.5 * 2 (ends at the termination); t=2: 3 + 0.5 * 4 + 0.25 * 5 (truncation)
    assert got.tolist() == [2.0, 2.0, 6.25, 6.5, 5.0, 6.0]
    discount = torch.cat((out["next", "discount"][0, :, 0], tail["next", "discount"][0, :, 0]))
    assert discount.tolist() == [0.25, 0.5, 0.125, 0.25, 0.5, 0.5]
    next_obs = torch.cat((out["next", "obs"][0, :, 0], tail["next", "obs"][0, :, 0]))
    assert next_obs.tolist() == [2.0, 2.0, 5.0, 5.0, 5.0, 6.0]
    assert out["next", "terminated"][0, :2, 0].tolist() == [True, True]
    assert not out["next", "terminated"][0, 2:, 0].any()
    assert returns.flush() is None


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(2, 6),
    gamma=st.sampled_from([0.5, 0.9, 0.999]),
    pieces=st.lists(st.integers(1, 7), min_size=1, max_size=5),
    data=st.data(),
)
def test_pushes_then_flush_give_every_steps_transition_once(n, gamma, pieces, data):
    """However the steps arrive in batches, each step becomes one transition equal to the
    written-out n-step sum, in order."""
    length = sum(pieces)
    flags = data.draw(st.lists(st.sampled_from([0, 1, 2]), min_size=length, max_size=length))
    rewards = torch.tensor(data.draw(st.lists(st.integers(-5, 5), min_size=length,
                                              max_size=length)), dtype=torch.float32)  # fmt: skip
    done = torch.tensor([f > 0 for f in flags])
    terminated = torch.tensor([f == 1 for f in flags])
    returns = NStepReturns(n, gamma, KEY)
    outs, start = [], 0
    for size in pieces:
        sl = slice(start, start + size)
        outs.append(returns.push(steps(rewards[None, sl], done[None, sl], terminated[None, sl],
                                       start)))  # fmt: skip
        start += size
    tail = returns.flush()
    if tail is not None:
        outs.append(tail)
    got = torch.cat([o.reshape(-1) for o in outs])
    expected = reference(rewards, done, terminated, n, gamma)
    assert got["obs"][:, 0].tolist() == [float(e[0]) for e in expected]
    sums = torch.tensor([e[1] for e in expected])
    torch.testing.assert_close(got["next", "reward"][:, 0], sums, rtol=1e-5, atol=1e-5)
    discounts = torch.tensor([e[2] for e in expected])
    torch.testing.assert_close(got["next", "discount"][:, 0], discounts, rtol=1e-6, atol=0)
    assert got["next", "obs"][:, 0].tolist() == [float(e[3]) for e in expected]
    assert got["next", "terminated"][:, 0].tolist() == [e[4] for e in expected]


def test_bad_windows_are_refused():
    with pytest.raises(ValueError, match="n >= 2"):
        NStepReturns(1, 0.9, KEY)
    with pytest.raises(ValueError, match="gamma"):
        NStepReturns(3, 0.0, KEY)
    with pytest.raises(ValueError, match="n_step"):
        TrainConfig(n_step=0)


@pytest.mark.parametrize("critic", ["centralized", "team"])
def test_a_run_with_n_step_transitions_learns_from_discounted_sums(tmp_path, critic):
    """The replay holds each step once (the window's last steps are flushed at the epoch's
    end), with gamma^m beside the reward."""
    config = tiny(tmp_path, critic, epochs=1, n_step=5, critic=critic)
    result = train(config)
    from flockzoo.training.checkpoint import epoch_file, load_chunk

    chunk = load_chunk(epoch_file(result.run / "buffer", 0), 0)
    assert chunk.batch_size[0] == config.steps_per_epoch  # one world: a transition a step
    key = ("next", "discount") if critic == "team" else ("next", "robot", "discount")
    discount = chunk.get(key)
    assert float(discount.max()) <= config.gamma + 1e-6
    assert float(discount.min()) >= config.gamma**5 - 1e-6
    assert (discount < config.gamma - 1e-6).any()


@pytest.mark.slow
def test_resume_of_an_n_step_run_equals_the_uninterrupted_one(tmp_path, monkeypatch):
    config = tiny(tmp_path, "interrupted", epochs=3, n_step=4)
    train_until_killed(config, 1, monkeypatch)
    resumed = train(TrainConfig(), resume=config.out)
    reference_run = train(dataclasses.replace(config, out=str(tmp_path / "reference")))
    assert comparable(resumed.rows) == comparable(reference_run.rows)
