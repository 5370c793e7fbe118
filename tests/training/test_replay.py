"""The trainer's replay buffer against TorchRL's `ReplayBuffer(LazyTensorStorage,
RandomSampler)`: the same samples, draw for draw, through the ring's wrap-around."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers import RandomSampler

from flockzoo.training.replay import TransitionReplay


def _transitions(rows: int, start: int) -> TensorDict:
    """Rows numbered from `start`, with nested keys and several dtypes and shapes."""
    ids = torch.arange(start, start + rows)
    return TensorDict(
        {
            ("robot", "observation"): ids[:, None, None].float().expand(rows, 3, 4).clone(),
            "state": ids[:, None, None, None].float().expand(rows, 2, 2, 3).clone(),
            ("next", "robot", "reward"): ids[:, None, None].float().expand(rows, 3, 1).clone(),
            ("next", "terminated"): (ids % 3 == 0)[:, None],
        },
        batch_size=(rows,),
    )


@pytest.mark.parametrize(("capacity", "rows"), [(50, 7), (10, 4), (6, 9)])
def test_samples_equal_torchrl_replay_draw_for_draw(capacity: int, rows: int) -> None:
    ours = TransitionReplay(capacity, batch_size=5)
    theirs = ReplayBuffer(
        storage=LazyTensorStorage(capacity), sampler=RandomSampler(), batch_size=5
    )
    torch.manual_seed(0)
    for step in range(8):
        batch = _transitions(rows, step * rows)
        ours.extend(batch)
        if rows <= capacity:  # TorchRL's ring takes a batch larger than itself in no set order
            theirs.extend(batch)
        assert len(ours) == min((step + 1) * rows, capacity)
        state = torch.get_rng_state()
        a = ours.sample()
        if rows <= capacity:
            torch.set_rng_state(state)
            b = theirs.sample()
            assert set(a.keys(True, True)) == set(b.keys(True, True))
            for key in a.keys(True, True):
                assert torch.equal(a.get(key), b.get(key)), (step, key)
        # only the last `capacity` rows are held
        held = a.get("state")[:, 0, 0, 0]
        newest = (step + 1) * rows
        assert ((held >= newest - capacity) & (held < newest)).all()


def test_bad_use_is_named() -> None:
    with pytest.raises(ValueError, match="capacity and batch_size"):
        TransitionReplay(0, 32)
    replay = TransitionReplay(10, 4)
    with pytest.raises(ValueError, match="empty"):
        replay.sample()
    replay.extend(_transitions(3, 0))
    with pytest.raises(ValueError, match="keys"):
        replay.extend(_transitions(3, 3).exclude("state"))
    with pytest.raises(ValueError, match="shape"):
        bad = _transitions(3, 3)
        bad.set("state", torch.zeros(3, 2, 2, 4))
        replay.extend(bad)
    with pytest.raises(ValueError, match="one batch dimension"):
        replay.extend(_transitions(4, 0).reshape(2, 2))
    assert len(replay) == 3  # the refused batches wrote nothing


def test_keys_in_another_order_are_the_same_columns() -> None:
    """A resumed run extends with replay chunks read from disk, whose keys may come in
    another order than the collector's."""
    replay = TransitionReplay(10, 4)
    replay.extend(_transitions(3, 0))
    batch = _transitions(3, 3)
    reordered = TensorDict(
        {key: batch.get(key) for key in reversed(list(batch.keys(True, True)))},
        batch_size=(3,),
    )
    replay.extend(reordered)
    torch.manual_seed(0)
    sample = replay.sample()
    ids = sample.get("state")[:, 0, 0, 0]
    assert torch.equal(sample.get(("robot", "observation"))[:, 0, 0], ids)
    assert torch.equal(sample.get(("next", "terminated"))[:, 0], ids.long() % 3 == 0)
