"""Training with remote collectors on Ray (``--ray-address``), and no Ray without it."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
import textwrap

import pytest
import torch

from flockzoo.training import TrainConfig, builders, train
from tests.training.interrupt import train_until_killed

# slow: Ray clusters and remote collectors: -m "not slow" deselects them, .ci/run runs them
pytestmark = pytest.mark.slow

TINY = dict(
    agents=4,
    epochs=2,
    steps_per_epoch=20,
    update_every=10,
    warmup_steps=10,
    max_cycles=30,
    progress=False,
)


def test_ray_fields_are_validated():
    with pytest.raises(ValueError, match="ray_collectors needs ray_address"):
        TrainConfig(ray_collectors=2)
    with pytest.raises(ValueError, match="exclude each other"):
        TrainConfig(ray_address="auto", workers=2)
    with pytest.raises(ValueError, match="CPU only"):
        TrainConfig(ray_address="auto", device="cuda")
    with pytest.raises(ValueError, match="ray_collectors"):
        TrainConfig(ray_address="auto", ray_collectors=0)
    config = TrainConfig(ray_address="auto", ray_collectors=3, num_envs=2, update_every=50)
    assert config.derived.worlds == 6
    assert config.derived.frames_per_batch == 300


def test_missing_ray_raises_with_the_install_hint(monkeypatch):
    from flockzoo._ray import require_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    with pytest.raises(ImportError, match=r"(flockzoo|\.)\[distributed\]"):
        require_ray()


NO_RAY_RUN = """
import json, sys
if sys.argv[1] == "blocked":
    sys.modules["ray"] = None  # as if Ray were not installed: importing it fails
from flockzoo.training import TrainConfig, train
train(TrainConfig(agents=4, epochs=1, steps_per_epoch=10, update_every=10, warmup_steps=10,
                  max_cycles=30, progress=False, out=sys.argv[2]))
ray = sys.modules.get("ray")
print(json.dumps({
    "distributed": "flockzoo.training.distributed" in sys.modules or "flockzoo._ray" in sys.modules,
    "ray_imported": ray is not None,
    "ray_running": ray is not None and ray.is_initialized(),
}))
"""


@pytest.mark.parametrize("ray_installed", ["importable", "blocked"])
def test_training_without_an_address_never_touches_ray(tmp_path, ray_installed):
    """A plain run neither needs Ray nor starts or joins a Ray runtime. (With Ray installed,
    TorchRL's replay-buffer package imports the ``ray`` module itself; nothing runs.)"""
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
    script = textwrap.dedent(NO_RAY_RUN)
    args = [sys.executable, "-c", script, ray_installed, str(tmp_path / "run")]
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout.strip().splitlines()[-1])
    assert report["distributed"] is False
    assert report["ray_running"] is False
    if ray_installed == "blocked":
        assert report["ray_imported"] is False


def ray_config(tmp_path, name: str, **overrides) -> TrainConfig:
    # the process is already connected (fixture): "auto" is kept as is and not consulted
    return TrainConfig(
        **{**TINY, "ray_address": "auto", "ray_collectors": 2, **overrides},
        out=str(tmp_path / name),
    )


def test_two_remote_collectors_train_and_resume(tmp_path, local_ray, monkeypatch):
    """A tiny run on two Ray collectors, interrupted after epoch 0 and resumed: both epochs'
    rows are written, finite, and count both collectors' worlds."""
    config = ray_config(tmp_path, "ray")
    train_until_killed(config, 0, monkeypatch)
    result = train(TrainConfig(), resume=config.out)

    assert local_ray.is_initialized()  # the run used the test's connection and left it open
    rows = result.rows
    assert [r["epoch"] for r in rows] == [0, 1]
    per_epoch = TINY["steps_per_epoch"] * 2  # one world per collector, two collectors
    assert [r["frames"] for r in rows] == [per_epoch, 2 * per_epoch]
    assert [r["updates"] for r in rows] == [20, 40]  # warm-up is done after the first batch
    for key in ("reward", "q_value", "critic_loss", "alignment", "polarization"):
        assert all(math.isfinite(r[key]) for r in rows), key
    written = list(csv.DictReader(open(result.run / "metrics.csv")))
    assert [int(r["epoch"]) for r in written] == [0, 1]
    assert (result.run / "checkpoints").is_dir()


def test_remote_collectors_get_own_seeds_and_the_learners_weights(tmp_path, local_ray):
    config = ray_config(tmp_path, "sync")
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    noise = builders.make_exploration(config, env)
    policy = builders.exploration_policy(actor, noise)
    collection = builders.make_collector(config, env, policy)
    try:
        batches = iter(collection)
        batch = next(batches)
        assert batch.shape[0] == 2  # one slice per collector, stacked
        action = batch.get(("robot", "action"))
        assert not torch.equal(batch[0].get("state"), batch[1].get("state"))  # env seeds
        assert action.abs().sum() > 0
        with torch.no_grad():
            for p in actor.parameters():
                p.zero_()
            noise.sigma.zero_()  # a buffer of the policy: it travels with the weights
        collection.update_policy_weights_()
        after = next(batches).get(("robot", "action"))
        assert torch.count_nonzero(after) == 0  # zero actor, no noise: zero actions
    finally:
        collection.shutdown()
    assert local_ray.is_initialized()


def test_the_learner_waits_minutes_not_seconds_for_remote_collectors(monkeypatch):
    # TorchRL's fixed 60 s weight-sync wait failed CI on a loaded 2-core machine
    ray_sync = pytest.importorskip("torchrl.weight_update._ray")
    from datetime import timedelta

    from flockzoo.training.distributed import WEIGHT_SYNC_TIMEOUT, patient_weight_sync

    monkeypatch.setattr(ray_sync, "_DIST_TIMEOUT", timedelta(seconds=60))
    patient_weight_sync()
    assert ray_sync._DIST_TIMEOUT == WEIGHT_SYNC_TIMEOUT >= timedelta(minutes=5)
    monkeypatch.setattr(ray_sync, "_DIST_TIMEOUT", timedelta(hours=1))
    patient_weight_sync()  # a longer wait is kept
    assert ray_sync._DIST_TIMEOUT == timedelta(hours=1)
