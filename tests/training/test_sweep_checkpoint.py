"""A trained actor in a sweep runs in worlds with the interface it was trained with.

An actor trained on world-frame actions (the paper's CNN actor's frame) must not be swept in
body-frame worlds: the sweep applies the checkpoint's policy-interface fields
(`flockzoo.config.POLICY_INTERFACE`) to that policy's worlds, and only to its worlds.
"""

from __future__ import annotations

import pytest

from flockzoo.baselines import policy_factory
from flockzoo.batched import BatchedFlock
from flockzoo.config import FlockConfig
from flockzoo.evaluation import SweepSpec, sweep
from flockzoo.evaluation.episodes import evaluate_on
from flockzoo.evaluation.sweep import checkpoint_factory
from flockzoo.training import CheckpointError, checkpoint, train
from flockzoo.training.checkpoint import epoch_file
from flockzoo.training.sources import source_policy

from .tiny import tiny

CYCLES = 25


@pytest.fixture(scope="module")
def world_frame_run(tmp_path_factory):
    config = tiny(tmp_path_factory.mktemp("runs"), "world", env_options={"action_frame": "world"})
    return train(config).run


def _direct(policy, **options):
    config = FlockConfig.from_options({"max_cycles": CYCLES, **options})
    core = BatchedFlock(num_envs=2, n_agents=9, scenario="open", config=config)
    return evaluate_on(core, policy, 2, 0).summary()


def test_checkpoint_factory_carries_the_interface_it_was_trained_with(world_frame_run):
    factory = checkpoint_factory(world_frame_run)
    assert factory.env_options["action_frame"] == "world"
    assert factory.env_options["lidar_beams"] == FlockConfig().lidar_beams
    assert "reward_speed" not in factory.env_options  # the task's fields stay the sweep's


def test_checkpoint_factory_reads_the_checkpoint_once(world_frame_run, monkeypatch):
    reads = []
    real = checkpoint.read_record

    def counted(path, kind, what=None):
        reads.append(kind)
        return real(path, kind, what)

    monkeypatch.setattr(checkpoint, "read_record", counted)
    factory = checkpoint_factory(world_frame_run)
    assert reads == ["checkpoint"]
    assert factory.env_options["action_frame"] == "world"


def test_checkpoint_factory_names_a_corrupt_or_missing_checkpoint(world_frame_run, tmp_path):
    raw = bytearray(epoch_file(world_frame_run / "checkpoints", 1).read_bytes())
    raw[-1] ^= 0xFF  # one flipped byte in the weights
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match=r"bad\.pt is corrupt: its SHA-256 does not match"):
        checkpoint_factory(bad)
    with pytest.raises(CheckpointError, match=r"missing\.pt does not exist"):
        checkpoint_factory(tmp_path / "missing.pt")


def test_sweep_runs_each_policy_in_its_own_frame(world_frame_run):
    spec = SweepSpec(policies=("path",), checkpoints={"learned": str(world_frame_run)},
                     seeds=(0,), episodes=2, max_cycles=CYCLES, plots=False, media=False,
                     progress=False)  # fmt: skip
    rows = {row["policy"]: row for row in sweep(spec).rows}
    learned = source_policy(world_frame_run)
    in_world = _direct(learned, action_frame="world")
    in_body = _direct(learned, action_frame="body")
    for metric in ("alignment", "distance_travelled"):
        assert rows["learned"][metric] == pytest.approx(in_world[metric]), metric
    assert in_world["alignment"] != pytest.approx(in_body["alignment"])  # the frame matters
    path = _direct(policy_factory("path")(FlockConfig(max_cycles=CYCLES), 0))
    assert rows["path"]["alignment"] == pytest.approx(path["alignment"])  # the sweep's worlds


@pytest.mark.parametrize("command", ["evaluate", "render"])
def test_evaluate_and_render_read_the_checkpoint_once(world_frame_run, monkeypatch, tmp_path,
                                                      command):  # fmt: skip
    """The run config (for the env) and the actor come from one read of the file."""
    from flockzoo.evaluation.runners import run_evaluation, run_render
    from flockzoo.specs import EvalSpec, RenderSpec

    reads = []
    real = checkpoint.read_record
    monkeypatch.setattr(checkpoint, "read_record", lambda *a, **k: reads.append(a) or real(*a, **k))
    if command == "evaluate":
        report = run_evaluation(EvalSpec(checkpoint=str(world_frame_run), episodes=1,
                                         max_cycles=CYCLES))  # fmt: skip
        assert report.env["action_frame"] == "world"  # the checkpoint's interface
    else:
        run_render(RenderSpec(checkpoint=str(world_frame_run), max_cycles=5,
                              out=str(tmp_path / "r.gif")))  # fmt: skip
    assert len(reads) == 1
