"""Collection on a Ray cluster: TorchRL's Ray collector behind the interface the loop uses.

`flockzoo train --ray-address ADDRESS --ray-collectors C` runs the env in C remote TorchRL
collectors (Ray actors, one CPU each, anywhere in the cluster) while the learner (replay
buffer, updates, checkpoints) stays in the driver process. The collector is built with
`torchrl.collectors.Collector(..., backend="ray", sync=True)`, the stable entry point in
TorchRL 0.14 and 0.15: every batch holds one slice from each remote collector, stacked in
collector order, so a batch has the same layout as `MultiSyncCollector`'s and the loop
does not know where the frames came from.

What each remote collector gets: its own env seed (the `--workers` offsets,
`seed + worker_seed_offset(c)`), its own torch seed for the exploration noise (a fresh Ray worker
would otherwise start every collector from torch's default seed, i.e. the same noise), the
run's thread count, and the policy's weights after every round of updates (the noise scale
is a buffer of the policy, so its annealing travels with the weights).

Resume: a checkpoint holds the learner's state (networks, targets, optimizers, noise scale,
replay buffer, the driver's generators), not the remote collectors' env and noise
generators, which restart from their seeds. A resumed Ray run therefore continues correctly
but is not bit-identical to an uninterrupted one; exact resume is promised for one local
worker only (docs/distributed.md).

Ray is imported here only, and only when
[`RayCollection`][flockzoo.training.distributed.RayCollection] is built.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack
from datetime import timedelta
from typing import TYPE_CHECKING

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDictBase
    from tensordict.nn import TensorDictSequential
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training.distributed", error) from error

from flockzoo._ray import ray_session
from flockzoo.envs.torchrl import FlockingEnv
from flockzoo.training.config import TrainConfig, worker_seed_offset
from flockzoo.training.envs import make_env

if TYPE_CHECKING:
    from torchrl.collectors import Collector


WEIGHT_SYNC_TIMEOUT = timedelta(minutes=10)
"""How long the learner waits for every remote collector to join TorchRL's weight-sync group."""


def patient_weight_sync() -> None:
    """Raise TorchRL's Ray weight-sync wait from its 60 s to `WEIGHT_SYNC_TIMEOUT`.

    TorchRL 0.14/0.15 waits a fixed 60 s (the private `_DIST_TIMEOUT` of
    `torchrl.weight_update._ray`) for each remote collector to join the process group that
    carries the weights. A Ray actor that must first import torch and torchrl on a busy node
    can take longer: on the 2-core CI machine, shared with three other jobs, the learner gave
    up with `DistStoreError: wait timeout after 60000ms`. Nothing else changes; where the
    constant is gone (another TorchRL version) this does nothing.
    """
    try:
        from torchrl.weight_update import _ray as ray_sync
    except ImportError:
        return
    current = getattr(ray_sync, "_DIST_TIMEOUT", None)
    if isinstance(current, timedelta) and current < WEIGHT_SYNC_TIMEOUT:
        ray_sync._DIST_TIMEOUT = WEIGHT_SYNC_TIMEOUT


class RemoteEnvFactory:
    """Builds collector `worker`'s env inside its Ray actor, seeding that process first.

    A module-level class (not a closure) so Ray pickles it by reference: the remote node
    imports flockzoo, which must therefore be installed there.
    """

    def __init__(self, config: TrainConfig, worker: int) -> None:
        self.config = config
        self.worker = worker

    def __call__(self) -> FlockingEnv:
        offset = worker_seed_offset(self.worker)
        torch.set_num_threads(self.config.threads)
        torch.manual_seed(self.config.seed + offset)  # the exploration noise of this actor
        return make_env(self.config, seed_offset=offset)


class RayCollection:
    """C remote collectors on Ray, iterated, reset and updated like a local collector.

    Attaches to `config.ray_address` on construction (unless the process is already
    connected) and detaches on [`shutdown`][flockzoo.training.distributed.RayCollection.shutdown].
    Weights are pushed to every collector on construction, so a policy loaded afterwards (resume)
    must be pushed again with
    [`update_policy_weights_`][flockzoo.training.distributed.RayCollection.update_policy_weights_]
    before collection.
    """

    def __init__(self, config: TrainConfig, policy: TensorDictSequential) -> None:
        if config.ray_address is None:
            raise ValueError("RayCollection needs TrainConfig.ray_address")
        self._stack = ExitStack()
        self._ray = self._stack.enter_context(ray_session(config.ray_address))
        try:
            self.collector = self._build(config, policy)
        except BaseException:
            self._stack.close()
            raise
        self._stack.callback(self.collector.shutdown)
        self.update_policy_weights_()

    @staticmethod
    def _build(config: TrainConfig, policy: TensorDictSequential) -> Collector:
        from torchrl.collectors import Collector

        patient_weight_sync()
        derived = config.derived
        count = config.ray_collectors
        return Collector(
            [RemoteEnvFactory(config, c) for c in range(count)],
            policy,
            backend="ray",
            num_collectors=count,
            sync=True,
            frames_per_batch=derived.frames_per_batch,  # split evenly over the collectors
            # the Ray collector stops at total_frames (it has no "run forever" value)
            total_frames=derived.total_steps * derived.worlds,
            device=config.device,
            backend_options={
                "remote_configs": {"num_cpus": 1, "num_gpus": 0},
                "collector_kwargs": {"auto_register_policy_transforms": False},
            },
        )

    def __iter__(self) -> Iterator[TensorDictBase]:
        return iter(self.collector)

    def reset(self) -> None:
        """Start fresh episodes in every remote collector (the loop does this each epoch)."""
        remote = self.collector.remote_collectors
        self._ray.get([c.reset.remote() for c in remote])

    def update_policy_weights_(self) -> None:
        """Send the learner's current policy weights to every remote collector."""
        self.collector.update_policy_weights_()

    def shutdown(self) -> None:
        """Stop the remote collectors and detach from Ray (a cluster keeps running)."""
        self._stack.close()
