"""The trainer's one-process collector: TorchRL `Collector`'s batches without its per-step cost.

With one worker, the trainer collected with `torchrl.collectors.Collector` over
[`FlockingEnv`][flockzoo.envs.torchrl.FlockingEnv]. At n = 9 nearly all of its per-step
cost was not the simulator or the actor but TensorDict bookkeeping (building the step's
output, `step_mdp`, the reset merge, the policy's key routing), and it added up to a real
share of a whole `flockzoo train` run (docs/performance.md).

[`InlineCollector`][flockzoo.training.collection.InlineCollector] does the same steps on
plain tensors: the actor's network on the carried observation (or state grid), the
exploration module's Gaussian noise and projection, `BatchedFlock.step`, and the partial reset
of finished worlds, written into one preallocated (B, T) batch. It yields batches with
TorchRL's keys, shapes, dtypes and values, bit for bit, including `("collector",
"traj_ids")` and the one noise draw that `Collector`'s construction makes (its dry run of the
policy), so a run takes the same random numbers and gives the same numbers as before.
tests/training/test_collection.py checks this batch by batch against TorchRL's collector,
across time limits, goal terminations and `reset()`.

Worker processes (`workers > 1`) and Ray keep TorchRL's collectors.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict, TensorDictBase
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from tensordict.utils import unravel_key
    from torchrl.modules import AdditiveGaussianModule
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

from flockzoo.envs.torchrl import GROUP, FlockingEnv

_FLAGS = ("done", "terminated", "truncated")


class InlineCollector:
    """Batches of `frames_per_batch` env steps (T = frames_per_batch / B per world) from `env`
    with `policy` = `TensorDictSequential(actor, AdditiveGaussianModule)`, as TorchRL's
    `Collector(env, policy, frames_per_batch, total_frames=-1)` yields them.

    The interface is the part of TorchRL's collector the trainer uses: iteration (endless),
    `reset()` (every world starts a new episode) and `shutdown()`. The actor's weights are
    read at every step, so updates take effect at once, as with an in-process `Collector`.

    Raises:
        TypeError: `policy` is not an actor `TensorDictModule` followed by an
            `AdditiveGaussianModule` writing the same action key.
        ValueError: `frames_per_batch` is not a positive multiple of the env's worlds.
    """

    def __init__(
        self, env: FlockingEnv, policy: TensorDictSequential, frames_per_batch: int
    ) -> None:
        self.actor, self.noise = _split_policy(policy)
        worlds = env.core.num_envs
        if frames_per_batch <= 0 or frames_per_batch % worlds:
            raise ValueError(
                f"frames_per_batch={frames_per_batch} must be a positive multiple of the "
                f"env's {worlds} worlds"
            )
        self.env, self.core = env, env.core
        self.steps = frames_per_batch // worlds
        space = self.noise.spec[self.noise.action_key].space
        # the action box: what the noise module's `spec.project` clamps to (it returns an
        # action inside the box unchanged, which clamp does too)
        self._low, self._high = space.low.to(env.device), space.high.to(env.device)
        self._next_traj = 0
        with torch.no_grad():
            self._start_all()
            # TorchRL's Collector runs the policy once on a fake tensordict when it is built,
            # which draws one noise sample from the global generator; drawn here too, so that
            # a run's random numbers (and so its numbers) are those of the TorchRL collector
            self._noise_sample((worlds, self.core.n_agents, 2), env.device)

    # -- the collector interface ---------------------------------------------------------------

    def __iter__(self) -> Iterator[TensorDictBase]:
        while True:
            yield self.rollout()

    def reset(self) -> None:
        """Every world starts a new episode (and a new trajectory id)."""
        with torch.no_grad():
            self._start_all()

    def shutdown(self) -> None:
        """Nothing to stop (no worker processes); here for the collector interface."""

    # -- one batch -----------------------------------------------------------------------------

    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        """The next (B, T) batch; finished worlds are reset as they finish."""
        core, b, t_max = self.core, self.core.num_envs, self.steps
        root, nxt = _Steps(self.core.info_keys), _Steps(self.core.info_keys)
        actions, rewards, trajs = [], [], []
        for _ in range(t_max):
            root.add(self._obs, self._state, self._info, self._flags)
            trajs.append(self._traj)
            action = self._act()
            actions.append(action)
            result = core.step(action)  # new tensors on every step (nothing is overwritten)
            terminated = result.terminated.reshape(b, 1)
            truncated = result.truncated.reshape(b, 1)
            flags = (terminated | truncated, terminated, truncated)
            state = core.state()
            nxt.add(result.obs, state, result.info_table, flags)
            rewards.append(result.reward.unsqueeze(-1).to(torch.float32))
            self._carry(result.obs, state, result.info_table, flags)
        n = core.n_agents
        return TensorDict(
            {
                **root.fields(n, action=torch.stack(actions, 1)),
                "collector": {"traj_ids": torch.stack(trajs, 1)},
                "next": nxt.fields(n, reward=torch.stack(rewards, 1)),
            },
            batch_size=(b, t_max),
            device=self.env.device,
        )

    # -- the steps -----------------------------------------------------------------------------

    def _act(self) -> torch.Tensor:
        """The actor's action plus the exploration noise, projected into the action box (as
        `AdditiveGaussianModule` under `ExplorationType.RANDOM`, the collector's default)."""
        inputs = {(GROUP, "observation"): self._obs, "state": self._state}
        action = self.actor.module(*(inputs[unravel_key(k)] for k in self.actor.in_keys))
        noise = self._noise_sample(action.shape, action.device)
        return torch.clamp(action + noise * self.noise.sigma, self._low, self._high)

    def _noise_sample(
        self, shape: torch.Size | tuple[int, ...], device: torch.device
    ) -> torch.Tensor:
        """One standard-normal draw of `shape` on `device`, made as `AdditiveGaussianModule`
        makes it (`torch.normal` of its mean and std buffers, expanded; moved, not cast), so
        the values and their dtype are the same."""
        mean = self.noise.mean.expand(shape)
        std = self.noise.std.expand(shape)
        if not mean.dtype.is_floating_point:
            mean = mean.to(torch.get_default_dtype())
        if not std.dtype.is_floating_point:
            std = std.to(torch.get_default_dtype())
        return torch.normal(mean=mean, std=std).to(device)

    def _carry(
        self,
        obs: torch.Tensor,
        state: torch.Tensor,
        info: torch.Tensor,
        flags: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
    ) -> None:
        """Make the step's result the next step's input; finished worlds are reset and start
        new trajectories (TorchRL's `step_and_maybe_reset`: only their entries are replaced)."""
        done = flags[0].reshape(-1)
        self._obs, self._state, self._info, self._flags = obs, state, info, flags
        if not bool(done.any()):
            return
        self._new_trajectories(done)
        fresh = self.core.reset(mask=done)

        def reset_worlds(new: torch.Tensor, old: torch.Tensor) -> torch.Tensor:
            return torch.where(done.view(-1, *([1] * (old.dim() - 1))), new, old)

        self._obs = reset_worlds(fresh, obs)
        self._state = reset_worlds(self.core.state(), state)
        self._info = info.masked_fill(done.view(-1, 1), 0)
        going = ~flags[0]  # a reset world starts with every flag down
        self._flags = (flags[0] & going, flags[1] & going, flags[2] & going)

    def _start_all(self) -> None:
        """Reset every world (TorchRL: `env.reset()` and fresh trajectory ids for all)."""
        core, b = self.core, self.core.num_envs
        dev = self.env.device
        self._obs = core.reset()
        self._state = core.state()
        self._info = torch.zeros((b, len(core.info_keys)), dtype=core.world.dtype, device=dev)
        false = torch.zeros((b, 1), dtype=torch.bool, device=dev)
        self._flags = (false, false.clone(), false.clone())
        self._traj = torch.arange(self._next_traj, self._next_traj + b, device=dev)
        self._next_traj += b

    def _new_trajectories(self, done: torch.Tensor) -> None:
        """Fresh ids, in world order, for the worlds that just finished."""
        count = int(done.sum())
        ids = torch.arange(self._next_traj, self._next_traj + count, device=self._traj.device)
        self._traj = self._traj.masked_scatter(done, ids)
        self._next_traj += count


class _Steps:
    """One side (root or "next") of a batch, step by step: observations (B, n, D), state
    grids (B, k, k, C), metric tables (B, K) and the three world flags (B, 1), stacked to
    (B, T, ...) at the end."""

    def __init__(self, keys: tuple[str, ...]) -> None:
        self.keys = keys  # the metric names of the table's columns (the core's info_keys)
        self.obs: list[torch.Tensor] = []
        self.state: list[torch.Tensor] = []
        self.info: list[torch.Tensor] = []
        self.flags: list[tuple[torch.Tensor, ...]] = []

    def add(
        self,
        obs: torch.Tensor,
        state: torch.Tensor,
        info: torch.Tensor,
        flags: tuple[torch.Tensor, ...],
    ) -> None:
        self.obs.append(obs)
        self.state.append(state)
        self.info.append(info)
        self.flags.append(flags)

    def fields(self, n: int, **group: torch.Tensor) -> dict:
        """The side's entries: world flags, "state", "info" (one contiguous (B, T) tensor
        per metric) and the robot group (observations, flags copied to each robot, and
        `group`'s extra entries: the action or the reward)."""
        table = torch.stack(self.info, 1)  # (B, T, K)
        flags = [torch.stack(each, 1) for each in zip(*self.flags, strict=True)]  # 3 x (B, T, 1)
        b, t = table.shape[:2]
        copies = [flag.unsqueeze(2).expand(b, t, n, 1).contiguous() for flag in flags]
        columns = table.permute(2, 0, 1).contiguous().unbind(0)  # one contiguous (B, T) each
        return {
            **dict(zip(_FLAGS, flags, strict=True)),
            "state": torch.stack(self.state, 1),
            "info": dict(zip(self.keys, columns, strict=True)),
            GROUP: {
                "observation": torch.stack(self.obs, 1),
                **dict(zip(_FLAGS, copies, strict=True)),
                **group,
            },
        }


def _split_policy(policy: TensorDictSequential) -> tuple[TensorDictModule, AdditiveGaussianModule]:
    """The actor and the noise module of the trainer's exploration policy (checked)."""
    modules: list = list(policy.module) if isinstance(policy, TensorDictSequential) else []
    if (
        len(modules) != 2
        or not isinstance(modules[0], TensorDictModule)
        or not isinstance(modules[1], AdditiveGaussianModule)
    ):
        raise TypeError(
            "InlineCollector takes TensorDictSequential(actor, AdditiveGaussianModule) "
            f"(builders.exploration_policy), got {type(policy).__name__}"
        )
    actor, noise = modules
    known = {(GROUP, "observation"), "state"}
    inputs = [unravel_key(k) for k in actor.in_keys]
    if any(k not in known for k in inputs) or list(actor.out_keys) != [noise.action_key]:
        raise TypeError(
            f"InlineCollector: the actor must read {sorted(map(str, known))} and write "
            f"{noise.action_key}, it reads {actor.in_keys} and writes {actor.out_keys}"
        )
    return actor, noise
