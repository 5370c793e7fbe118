"""The TorchRL recipe (examples/torchrl_ddpg.py): its pieces do what its docstring says.

tests/test_examples.py runs the script as a user would (``--tiny``, a subprocess); these
import it and check, in a few seconds, what a passing exit code cannot: the actor is
decentralized and the critic centralized, a short run changes the actor with finite losses,
and the saved file is the ``SharedActorNet`` weights, whose actions stay in the action bounds.
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path

import pytest
import torch

pytest.importorskip("torchrl", reason='needs the train extra: pip install -e ".[train]"')

from flockzoo.nets.actor import SharedActorNet

# slow: a few hundred frames of training and one scored episode (about 10 s of CPU)
pytestmark = pytest.mark.slow

RECIPE = Path(__file__).resolve().parents[2] / "examples" / "torchrl_ddpg.py"
FRAMES = 300
N = 9


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("torchrl_ddpg_recipe", RECIPE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    yield module
    sys.modules.pop(spec.name, None)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _built(recipe, frames: int = FRAMES):
    args = recipe.parse_args(["--tiny", "--frames", str(frames)])
    torch.manual_seed(0)
    env = recipe.make_env(1, seed=0, max_cycles=50)
    actor, critic, explore = recipe.make_model(env, 64, 0.2, 0.05, args.frames)
    return args, env, actor, critic, explore


def test_actor_is_decentralized_and_critic_centralized(recipe) -> None:
    _, env, actor, critic, _ = _built(recipe)
    td = env.reset()
    obs = td.get(recipe.OBS)
    assert obs.shape == (1, N, env.observation_spec[recipe.OBS].shape[-1])
    td = actor(td)
    action = td.get(recipe.ACTION).clone()
    # robot 3's observation changed: only robot 3's action may move
    td.set(recipe.OBS, obs.clone().index_fill_(1, torch.tensor([3]), 0.5))
    moved = (actor(td).get(recipe.ACTION) - action).abs().amax(-1)[0]
    assert moved[3] > 0 and torch.all(moved[torch.arange(N) != 3] == 0)

    td.set(recipe.OBS, obs)
    td.set(recipe.ACTION, action)
    q = critic(td).get(recipe.Q_VALUE).clone()
    assert q.shape == (1, N, 1)
    # robot 3's action changed: every robot's Q sees it (centralized), and the Q's differ
    # between robots (one shared net, but each robot's own entries say whose value it is)
    td.set(recipe.ACTION, action.clone().index_fill_(1, torch.tensor([3]), -1.0))
    changed = (critic(td).get(recipe.Q_VALUE) - q).abs()[0, :, 0]
    assert torch.all(changed > 0)
    assert q.std() > 0


def test_short_run_trains_the_actor_with_finite_losses(recipe) -> None:
    args, env, actor, critic, explore = _built(recipe)
    before = {k: v.clone() for k, v in actor.module.state_dict().items()}
    rows = recipe.train(args, env, actor, critic, explore)
    last = rows[-1]
    assert last["frames"] == FRAMES
    assert last["updates"] == FRAMES - args.warmup + args.frames_per_batch  # 1 per frame
    for key in ("reward", "q_value", "critic_loss", "actor_loss"):
        assert math.isfinite(last[key]), (key, last)
    after = actor.module.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before), "actor did not change"
    # --tiny evaluates every 100 frames (once updates began) and keeps the best actor
    evaluated = [r for r in rows if "eval_success" in r]
    assert [r["frames"] for r in evaluated] == [100, 200, 300]
    assert all(0.0 <= r["eval_success"] <= 1.0 for r in evaluated)
    assert sum(r.get("best", 0.0) for r in evaluated) >= 1
    # the exploring policy's actions are in the env's bounds too (noise projected on the spec)
    td = explore(env.reset())
    assert td.get(recipe.ACTION).abs().max() <= 1.0


def test_main_writes_the_shared_actor_net(recipe, tmp_path: Path, capsys) -> None:
    pytest.importorskip("rliable", reason="bench.score needs the bench-stats extra")
    assert recipe.main(["--tiny", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    line = next(x for x in printed.splitlines() if x.startswith("policy=torchrl_ddpg "))
    values = dict(pair.split("=") for pair in line.split()[1:])
    assert 0.0 <= float(values["success"]) <= 1.0 and 0.0 <= float(values["score"]) <= 1.0

    state = torch.load(tmp_path / "torchrl_ddpg_actor.pt", weights_only=True)
    obs_dim = state["mlp.0.weight"].shape[1]
    net = SharedActorNet(obs_dim)
    net.load_state_dict(state)  # strict: the file is exactly that net's weights
    obs = torch.randn(64, N, obs_dim) * 10  # far outside the observed range: still bounded
    action = net(obs)
    assert action.shape == (64, N, 2) and action.abs().max() <= 1.0
    assert torch.isfinite(action).all()
