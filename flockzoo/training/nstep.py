"""n-step returns: each stored transition carries the discounted reward of its next n steps.

Why: flock_v1 pays time (a cost every step until the flock arrives), and the discount that
makes the return mean time to goal is gamma = 0.999, a horizon of 1,000 steps. A TD(0) critic
moves its value one step along an episode per sweep of the target network (about 1 / tau
updates), so a flock that arrives after 400 steps needs ~400 / tau = 80,000 updates before
arriving sooner shows in Q at the start (docs/training.md has the measured Q against the
true return). With n-step returns (Sutton and Barto, ch. 7; Rainbow's multi-step targets,
Hessel et al. 2018; D4PG, Barth-Maron et al. 2018, for DDPG) the value moves n steps per
sweep. Off-policy, the n-step target is biased by the exploration noise of the steps it
sums; with the small noise of DDPG that is the usual trade (D4PG uses n = 5, Rainbow 3; the
time-to-goal horizon here asks for far more, docs/training.md compares n).

[`NStepReturns`][flockzoo.training.nstep.NStepReturns] works on the collector's (B, T) batches
as they come: it keeps the last n - 1 steps of every world until the steps after them
arrive, so every emitted transition has its full window unless the episode ended inside it
(then the window stops at the end: at a termination nothing is bootstrapped, at a truncation
the last observation is). `flush()` emits what is held with shortened windows, bootstrapping
from the last observation held, as at a truncation; the trainer flushes at the end of each
epoch, where the collector starts fresh episodes anyway, so an epoch's replay chunk holds
all of its transitions and a resumed run needs no held steps.

The transition of step t: the observation, state and action of t; the reward sum
`R = sum_{j<m} gamma^j r_{t+j}` over the m <= n steps of its window; the "next" entries
(observation, state, done flags) of step t + m - 1; and `discount = gamma^m`, under the same
key group as the reward, which the TD target uses in place of gamma:
`y = R + discount (1 - terminated) Q'(s', mu'(s'))`. With n = 1 none of this runs.
"""

from __future__ import annotations

import torch

from flockzoo._extras import missing_train_extra

try:
    import tensordict
    from tensordict import TensorDictBase
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

Key = tuple[str, ...]


def discount_key(reward_key: Key) -> Key:
    """Where a transition's `gamma^m` lives: beside its reward (shape of the reward)."""
    return (*reward_key[:-1], "discount")


class NStepReturns:
    """n-step transitions from consecutive (B, T) collector batches (module docstring).

    Args:
        n: the window, >= 2.
        gamma: the discount.
        reward_key: the learning reward's key under the batch's root, e.g. `("next",
            "reward")` (team critic) or `("next", "robot", "reward")` (per-robot critics);
            the done flag read beside it (`("next", ..., "done")`) ends a window.

    Raises:
        ValueError: n < 2 or gamma outside (0, 1].
    """

    def __init__(self, n: int, gamma: float, reward_key: Key) -> None:
        if n < 2:
            raise ValueError(f"n-step returns need n >= 2, got {n} (n = 1 is the plain TD target)")
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        self.n, self.gamma = n, gamma
        self.reward_key = reward_key
        self.discount_key = discount_key(reward_key)
        self._held: TensorDictBase | None = None

    def push(self, batch: TensorDictBase) -> TensorDictBase:
        """The n-step transitions that `batch` (B, T) completes, (B, T') with T' <= T + n - 1
        (possibly T' = 0); the last n - 1 steps are held for the next push."""
        steps = batch if self._held is None else tensordict.cat((self._held, batch), dim=1)
        ready = steps.shape[1] - (self.n - 1)
        ready = max(ready, 0)
        self._held = steps[:, ready:].clone()
        return self._transitions(steps, ready)  # ready = 0: none, with every key

    def flush(self) -> TensorDictBase | None:
        """Every held step as a transition with its window cut at the last step held (as at a
        truncation), and nothing held after; None when nothing was held."""
        held, self._held = self._held, None
        if held is None or held.shape[1] == 0:
            return None
        return self._transitions(held, held.shape[1])

    def _transitions(self, steps: TensorDictBase, count: int) -> TensorDictBase:
        """The transitions of the first `count` steps of `steps` (B, L), windows of up to n
        steps within `steps`."""
        length = steps.shape[1]
        reward = steps.get(self.reward_key)  # (B, L, ...) learning reward
        done_key = (*self.reward_key[:-1], "done")
        done = steps.get(done_key).reshape(steps.shape[0], length, -1).any(-1)  # (B, L)
        starts = torch.arange(count, device=reward.device)
        total = torch.zeros_like(reward[:, :count])
        used = torch.zeros((steps.shape[0], count), dtype=torch.long, device=reward.device)
        last = starts.expand(steps.shape[0], count).clone()  # the window's last step
        open_ = torch.ones((steps.shape[0], count), dtype=torch.bool, device=reward.device)
        extra = (1,) * (reward.dim() - 2)
        for k in range(self.n):
            index = starts + k
            inside = index < length
            if not bool(inside.any()):
                break
            index = index.clamp(max=length - 1)
            take = open_ & inside  # (B, count)
            weight = take.to(reward.dtype).reshape(*take.shape, *extra) * self.gamma**k
            total = total + weight * reward[:, index]
            used = used + take.long()
            last = torch.where(take, index.expand_as(last), last)
            open_ = take & ~done[:, index]
        out = steps[:, :count].exclude("next").clone()  # "next" comes from the window's end
        rows = torch.arange(steps.shape[0], device=reward.device).unsqueeze(1).expand_as(last)
        out.set("next", steps.get("next")[rows, last])  # indexing copies
        out.set(self.reward_key, total)
        discount = torch.full_like(total, self.gamma) ** used.to(total.dtype).reshape(
            *used.shape, *extra
        )
        out.set(self.discount_key, discount)
        return out
