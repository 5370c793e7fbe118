"""The BenchMARL task: config loading, specs as BenchMARL reads them, tiny experiments end to end.

Skipped without BenchMARL (install: docs/benchmarl.md).
"""

from __future__ import annotations

import importlib.util
import pickle

import pytest
import torch

# Not pytest.importorskip("benchmarl"): BenchMARL 1.5.2 imports only after flockzoo's torchrl
# shim (docs/benchmarl.md), and a broken integration must fail here, not skip.
if importlib.util.find_spec("benchmarl") is None:
    pytest.skip("BenchMARL is not installed (docs/benchmarl.md)", allow_module_level=True)

from tensordict import TensorDict
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

import flockzoo.integrations.benchmarl as bm
from flockzoo.evaluation import evaluate

# slow: BenchMARL experiments: -m "not slow" deselects them, .ci/run runs them
pytestmark = pytest.mark.slow

N = 9  # the brief's population: 9 robots, a 3 x 3 x 3 state grid


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _task(**config):
    return bm.FlockzooTask.FLOCKING.get_task({"n_agents": N, "max_cycles": 40, **config})


def _benchmarl_env(task, num_envs=2):
    """The env as BenchMARL's Experiment builds its training env: task transforms + RewardSum."""
    env = task.get_env_fun(num_envs=num_envs, continuous_actions=True, seed=0, device="cpu")()
    transforms = [*task.get_env_transforms(env), task.get_reward_sum_transform(env)]
    return TransformedEnv(env, Compose(*transforms))


# --- task config: never None, never partial -------------------------------------------------
def test_default_task_config_is_complete_whichever_way_it_is_loaded(tmp_path):
    defaults = bm.FlockzooTaskConfig().to_dict()
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    hydra_style = tmp_path / "hydra.yaml"
    hydra_style.write_text("defaults:\n  - _self_\nn_agents: 16\nenv_options:\n")

    assert bm.FlockzooTask.FLOCKING.get_task().config == defaults
    assert bm.FlockzooTask.FLOCKING.get_task(config=None).config == defaults
    assert bm.FlockzooTask.FLOCKING.get_from_yaml().config == defaults
    assert bm.FlockzooTask.FLOCKING.get_from_yaml(str(empty)).config == defaults
    assert bm.FlockzooClass(name="FLOCKING", config=None).config == defaults
    assert bm.FlockzooTask.FLOCKING.get_from_yaml(str(hydra_style)).config == {
        **defaults,
        "n_agents": 16,
    }
    partial = bm.FlockzooTask.FLOCKING.get_task({"scenario": "corridor"}).config
    assert partial == {**defaults, "scenario": "corridor"}


def test_task_survives_the_pickle_benchmarl_writes_to_config_pkl():
    task = _task(env_options={"reward_beta": 0.2})
    assert pickle.loads(pickle.dumps(task)) == task


@pytest.mark.parametrize(
    ("config", "error"),
    [
        ({"n_agent": 9}, TypeError),
        ({"reward_beta": 0.2}, TypeError),  # FlockConfig fields go under env_options
        ({"state": "image"}, ValueError),
        ({"reward_scale": 0.0}, ValueError),
        ({"n_agents": 0}, ValueError),
        ({"arrival": "bonus"}, ValueError),
        ({"gamma": 1.0}, ValueError),
        ({"env_options": {"reward_goal": 1.0}}, ValueError),  # arrival "value" replaces it
    ],
)
def test_bad_task_config_raises(config, error):
    with pytest.raises(error):
        bm.FlockzooTask.FLOCKING.get_task(config)


def test_unknown_flock_option_is_rejected_when_the_env_is_built():
    task = _task(env_options={"no_such_option": 1})
    with pytest.raises(TypeError):
        task.get_env_fun(1, True, 0, "cpu")()


def test_discrete_actions_are_refused():
    task = _task()
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    with pytest.raises(ValueError, match="continuous"):
        task.get_env_fun(1, False, 0, "cpu")


# --- specs and keys as BenchMARL reads them -------------------------------------------------
def test_reward_sum_finds_the_group_reward_and_specs_are_consistent():
    task = _task()
    env = _benchmarl_env(task)  # would raise "reward is not present in the reward spec"
    check_env_specs(env, seed=0)
    assert (task.group_map(env)) == {"robot": [f"robot_{i}" for i in range(N)]}
    assert ("robot", "reward") in env.reward_keys
    rollout = env.rollout(5)
    assert rollout["next", "robot", "episode_reward"].shape == (2, 5, N, 1)


def test_specs_given_to_benchmarl():
    task = _task()
    env = _benchmarl_env(task)
    obs = task.observation_spec(env)
    assert list(obs.keys(True, True)) == [("robot", "observation")]
    assert obs["robot", "observation"].shape[:-1] == (N,)
    action = task.action_spec(env)
    assert list(action.keys(True, True)) == [("robot", "action")]
    assert action["robot", "action"].shape == (N, 2)
    assert (action["robot", "action"].space.low == -1).all()
    assert task.state_spec(env)["state"].shape == (3 * 3 * 3,)  # flattened for MLP critics
    assert task.info_spec(env) is None and task.action_mask_spec(env) is None
    assert task.max_steps(env) == 40 and not task.has_render(env)


@pytest.mark.parametrize(("mode", "shape"), [("grid", (3, 3, 3)), ("none", None)])
def test_state_modes(mode, shape):
    task = _task(state=mode)
    env = _benchmarl_env(task)
    spec = task.state_spec(env)
    assert (spec is None) if shape is None else (spec["state"].shape == shape)


def test_learning_reward_is_the_centred_and_scaled_env_reward():
    task = _task(reward_offset=100.0, reward_scale=0.01)
    raw = task.get_env_fun(1, True, 0, "cpu")()
    learned = _benchmarl_env(task, num_envs=1)
    zero = TensorDict({("robot", "action"): torch.zeros(1, N, 2)}, batch_size=(1,))
    raw.set_seed(0)
    learned.set_seed(0)
    r_raw = raw.step(raw.reset().update(zero))["next", "robot", "reward"]
    r_learned = learned.step(learned.reset().update(zero))["next", "robot", "reward"]
    torch.testing.assert_close(r_learned, (r_raw - 100.0) * 0.01)


def test_arrival_is_paid_as_the_value_of_the_cap_not_the_raw_bonus():
    """flock_v0's arrival value (flock_v1's per-step cost needs none: goal_value 0)."""
    v0 = {"env_options": {"version": 0}, "reward_offset": 100.0, "reward_scale": 0.01}
    value_task, raw_task = _task(gamma=0.9, **v0), _task(arrival="raw", **v0)
    assert _task(gamma=0.9).options.goal_value == 0.0
    assert value_task.options.goal_value == pytest.approx(0.9 / 0.1 * 100.0 * 0.01)
    assert raw_task.options.goal_value == 0.0
    assert value_task.get_env_fun(1, True, 0, "cpu")().config.reward_goal == 0.0
    assert raw_task.get_env_fun(1, True, 0, "cpu")().config.reward_goal > 0.0
    env = raw_task.get_env_fun(1, True, 0, "cpu")()
    (arrival,) = [t for t in value_task.get_env_transforms(env) if isinstance(t, bm.ArrivalValue)]
    assert not any(isinstance(t, bm.ArrivalValue) for t in raw_task.get_env_transforms(env))
    reward = torch.full((2, N, 1), 0.5)
    terminated = torch.zeros(2, N, 1, dtype=torch.bool)
    terminated[1] = True  # world 1 reached the goal on this step, world 0 did not
    step = TensorDict({("robot", "reward"): reward, ("robot", "terminated"): terminated}, [2])
    out = arrival._step(TensorDict({}, [2]), step.clone())
    torch.testing.assert_close(out["robot", "reward"][0], reward[0])
    torch.testing.assert_close(out["robot", "reward"][1], reward[1] + 9.0)


def test_log_info_reports_the_success_rate_of_finished_episodes():
    done = torch.tensor([[True], [True], [False], [True]])
    terminated = torch.tensor([[True], [False], [False], [False]])
    batch = TensorDict({"next": {"done": done, "terminated": terminated}}, batch_size=(4,))
    assert bm.FlockzooClass.log_info(batch) == {"collection/success_rate": pytest.approx(1 / 3)}
    assert bm.FlockzooClass.log_info(batch[2:3]) == {}


# --- BenchMARL's own runner, end to end -----------------------------------------------------
TINY = {
    "max_n_frames": 300,
    "off_policy_collected_frames_per_batch": 100,
    "off_policy_n_envs_per_worker": 2,
    "off_policy_n_optimizer_steps": 4,
    "off_policy_train_batch_size": 32,
    "on_policy_collected_frames_per_batch": 100,
    "on_policy_n_envs_per_worker": 2,
    "on_policy_n_minibatch_iters": 2,
    "on_policy_minibatch_size": 50,
    "evaluation_interval": 200,
    "evaluation_episodes": 2,
}


@pytest.mark.parametrize("algorithm", ["maddpg", "mappo"])  # one off-policy, one on-policy
def test_tiny_benchmarl_experiment_with_9_robots(algorithm, tmp_path):
    config = bm.experiment_config(**TINY, save_folder=str(tmp_path))
    experiment = bm.make_experiment(algorithm, _task(), seed=0, config=config)
    experiment.run()

    assert experiment.total_frames == 300
    assert experiment.on_policy == (algorithm == "mappo")
    frames = bm.csv_scalars(experiment, "counters/total_frames")
    assert [value for _, value in frames] == [100.0, 200.0, 300.0]
    assert bm.csv_scalars(experiment, "eval/reward/episode_reward_mean")
    alignment = bm.csv_scalars(experiment, "collection/info/alignment")
    assert all(-1.0 <= value <= 1.0 for _, value in alignment)
    assert bm.csv_scalars(experiment, "collection/success_rate")  # 40-step episodes ended

    result = evaluate(bm.as_policy(experiment), n_agents=N, episodes=2, max_cycles=20)
    assert result.summary()["episodes"] == 2
    action = bm.as_policy(experiment)(torch.zeros(3, N, 40), torch.zeros(3, 3, 3, 3))
    assert action.shape == (3, N, 2) and action.abs().max() <= 1.0


def test_unknown_algorithm_or_field_raises(tmp_path):
    with pytest.raises(ValueError, match="unknown algorithm"):
        bm.make_experiment("qmix", _task(), 0, bm.experiment_config(save_folder=str(tmp_path)))
    with pytest.raises(TypeError, match="no field"):
        bm.experiment_config(max_frames=10)
