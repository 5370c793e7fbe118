"""The SB3 recipe's VecEnv (examples/sb3_ppo.py): what it fixes in SuperSuit's SB3 wrapper.

The recipe's smoke run is in tests/test_examples.py; these check the two fixes on a short
episode, and that the failure they work around is still there (if SuperSuit fixes it, the
pitfall in docs/other-libraries.md is out of date). Skipped without the sb3 extra.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

INSTALL = 'needs the sb3 extra: pip install -e ".[sb3]"'
ss = pytest.importorskip("supersuit", reason=INSTALL)
sb3 = pytest.importorskip("stable_baselines3", reason=INSTALL)

import flockzoo  # noqa: E402

# slow: SB3 imports and two tiny PPO runs (about 15 s of CPU): -m "not slow" deselects them
pytestmark = pytest.mark.slow

RECIPE = Path(__file__).resolve().parents[2] / "examples" / "sb3_ppo.py"
MAX_CYCLES = 5


@pytest.fixture(scope="module")
def recipe():
    spec = importlib.util.spec_from_file_location("sb3_ppo_recipe", RECIPE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses and pickling look modules up by name
    spec.loader.exec_module(module)
    yield module
    del sys.modules[spec.name]


def stacked(worlds: int = 2):
    """SuperSuit's gymnasium-style stack of `worlds` 9-robot worlds of MAX_CYCLES steps."""
    env = flockzoo.parallel_env(n_agents=9, max_cycles=MAX_CYCLES)
    return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), worlds, num_cpus=0)


def test_plain_supersuit_sb3_wrapper_cannot_be_seeded_by_ppo() -> None:
    venv = ss.concat_vec_envs_v1(
        ss.pettingzoo_env_to_vec_env_v1(flockzoo.parallel_env(n_agents=9, max_cycles=5)),
        1,
        num_cpus=0,
        base_class="stable_baselines3",
    )
    with pytest.raises(AttributeError, match="seed"):
        sb3.PPO("MlpPolicy", venv, n_steps=8, batch_size=8, seed=0)


def test_seeded_vec_env_resets_every_world_from_the_seed(recipe) -> None:
    first, again, other = (recipe.SeededVecEnv(stacked()) for _ in range(3))
    for venv, seed in ((first, 3), (again, 3), (other, 4)):
        venv.seed(seed)
    a, b, c = first.reset(), again.reset(), other.reset()
    assert a.shape == (18, 40)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert not np.array_equal(a[:9], a[9:]), "world 1 is reset with seed + 1, not seed"


def test_seeded_vec_env_marks_the_time_limit_as_truncation(recipe) -> None:
    venv = recipe.SeededVecEnv(stacked())
    venv.seed(0)
    venv.reset()
    zero = np.zeros((venv.num_envs, 2), np.float32)
    for step in range(1, MAX_CYCLES + 1):
        venv.step_async(zero)
        _, _, dones, infos = venv.step_wait()
        assert dones.dtype == bool
        assert dones.all() == (step == MAX_CYCLES)
    assert all(info["TimeLimit.truncated"] for info in infos)
    assert all(info["terminal_observation"].shape == (40,) for info in infos)


def test_ppo_trains_reproducibly_with_a_seed(recipe) -> None:
    def trained_action() -> np.ndarray:
        model = sb3.PPO(
            "MlpPolicy", recipe.SeededVecEnv(stacked(1)), n_steps=8, batch_size=24, seed=0
        )
        model.learn(total_timesteps=2 * 8 * 9)
        obs = np.full((1, 40), 0.5, np.float32)
        return model.predict(obs, deterministic=True)[0]

    np.testing.assert_array_equal(trained_action(), trained_action())
