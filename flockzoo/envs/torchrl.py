"""Native batched TorchRL env over [`flockzoo.batched.BatchedFlock`][flockzoo.batched.BatchedFlock].

B worlds step in one call, on CPU (compiled kernels) or CUDA (vectorized torch). Keys, with
batch size (B,) and n robots per world:

| key | shape | meaning |
|---|---|---|
| `("robot", "observation")` | (B, n, D) | local observations (flockzoo.task) |
| `("robot", "action")` | (B, n, 2) | body-frame desired velocity in [-1, 1] |
| `("robot", "reward")` | (B, n, 1) | per-robot reward (team reward default) |
| `("robot", flag)` | (B, n, 1) bool | the world's flags, copied to each robot |
| `flag` | (B, 1) bool | per-world episode flags |
| `"state"` | (B, k, k, C) | global state grid for critics |
| `("info", <metric>)` | (B,) | flock metrics of the step |

`flag` is each of `"done"`, `"terminated"` and `"truncated"`.

Finished worlds are reset individually through TorchRL's `"_reset"` masks (root or
`("robot", "_reset")`), so collectors keep the other worlds running.
"""

from __future__ import annotations

import os
from typing import Any

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Bounded, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.envs.torchrl (the TorchRL env)", error) from error

from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.geometry import Scenario

GROUP = "robot"


class FlockingEnv(EnvBase):
    """B flocking worlds as one TorchRL env (module docstring lists the keys).

    Args:
        num_envs: worlds B stepped together (the env's batch size).
        n_agents: robots per world.
        scenario: registered name, GeoJSON path or [`Scenario`][flockzoo.geometry.Scenario].
        max_cycles: steps before truncation.
        device: where tensors live; CUDA uses the vectorized torch backend.
        seed: seed of the first reset.
        **options: [`flockzoo.config.FlockConfig`][flockzoo.config.FlockConfig] fields and
            `scenario_seed`, `backend`, `dtype` (unknown names raise `TypeError`).
    """

    def __init__(
        self,
        num_envs: int = 1,
        n_agents: int = 9,
        scenario: str | os.PathLike[str] | Scenario = "open",
        max_cycles: int = 1000,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        **options: Any,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.core = BatchedFlock(
            num_envs=num_envs,
            n_agents=n_agents,
            scenario=scenario,
            max_cycles=max_cycles,
            seed=seed,
            device=device,
            **options,
        )
        self.n_agents = n_agents
        self._make_specs()

    @property
    def config(self) -> FlockConfig:
        """The frozen [`flockzoo.config.FlockConfig`][flockzoo.config.FlockConfig] of the worlds."""
        return self.core.config

    def _make_specs(self) -> None:
        core = self.core
        b, n, d = core.num_envs, core.n_agents, core.obs_dim
        low, high = core.layout.bounds(core.config)
        dev = self.device
        obs = Bounded(
            low=torch.as_tensor(low).expand(b, n, d).clone(),
            high=torch.as_tensor(high).expand(b, n, d).clone(),
            shape=(b, n, d),
            dtype=torch.float32,
            device=dev,
        )
        info = Composite(
            {k: Unbounded(shape=(b,), dtype=core.world.dtype, device=dev) for k in core.info_keys},
            shape=(b,),
            device=dev,
        )
        self.observation_spec = Composite(
            {
                GROUP: Composite(observation=obs, shape=(b, n), device=dev),
                "state": Bounded(
                    low=-1.0,
                    high=1.0,
                    shape=(b, *core.state_shape),
                    dtype=torch.float32,
                    device=dev,
                ),
                "info": info,
            },
            shape=(b,),
            device=dev,
        )
        self.action_spec = Composite(
            {
                GROUP: Composite(
                    action=Bounded(
                        low=-1.0, high=1.0, shape=(b, n, 2), dtype=torch.float32, device=dev
                    ),
                    shape=(b, n),
                    device=dev,
                )
            },
            shape=(b,),
            device=dev,
        )
        self.reward_spec = Composite(
            {
                GROUP: Composite(
                    reward=Unbounded(shape=(b, n, 1), dtype=torch.float32, device=dev),
                    shape=(b, n),
                    device=dev,
                )
            },
            shape=(b,),
            device=dev,
        )

        def flags(shape: tuple[int, ...]) -> dict[str, Categorical]:
            return {
                key: Categorical(2, shape=shape, dtype=torch.bool, device=dev)
                for key in ("done", "terminated", "truncated")
            }

        self.done_spec = Composite(
            {**flags((b, 1)), GROUP: Composite(flags((b, n, 1)), shape=(b, n), device=dev)},
            shape=(b,),
            device=dev,
        )

    # ------------------------------------------------------------------------------------------
    def _output(
        self,
        obs: torch.Tensor,
        terminated: torch.Tensor,
        truncated: torch.Tensor,
        info: dict[str, torch.Tensor],
    ) -> TensorDict:
        b, n = self.core.num_envs, self.n_agents
        terminated = terminated.reshape(b, 1)
        truncated = truncated.reshape(b, 1)
        done = terminated | truncated
        group = {
            "observation": obs,
            "done": done.unsqueeze(1).expand(b, n, 1).clone(),
            "terminated": terminated.unsqueeze(1).expand(b, n, 1).clone(),
            "truncated": truncated.unsqueeze(1).expand(b, n, 1).clone(),
        }
        return TensorDict(
            {
                GROUP: TensorDict(group, batch_size=(b, n), device=self.device),
                "state": self.core.state(),
                "info": TensorDict(info, batch_size=(b,), device=self.device),
                "done": done,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        mask = None
        if tensordict is not None:
            root = tensordict.get("_reset", None)
            nested = tensordict.get((GROUP, "_reset"), None)
            if root is not None:
                mask = root.reshape(self.core.num_envs, -1).any(-1)
            if nested is not None:
                nested = nested.reshape(self.core.num_envs, -1).any(-1)
                mask = nested if mask is None else mask | nested
        obs = self.core.reset(mask=mask)
        zeros = torch.zeros(self.core.num_envs, dtype=torch.bool, device=self.device)
        info = {
            k: torch.zeros(self.core.num_envs, dtype=self.core.world.dtype, device=self.device)
            for k in self.core.info_keys
        }
        return self._output(obs, zeros, zeros, info)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        result = self.core.step(action)
        out = self._output(result.obs, result.terminated, result.truncated, result.info)
        out.set((GROUP, "reward"), result.reward.unsqueeze(-1).to(torch.float32))
        return out

    def _set_seed(self, seed: int | None) -> None:
        self.core.seed(seed)
