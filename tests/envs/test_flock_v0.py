"""The versioned PettingZoo module ``flockzoo.flock_v0``: PettingZoo's own module-level tests,
the env/raw_env/parallel_env trio, and the package aliases."""

from __future__ import annotations

import functools
import subprocess
import sys

import pettingzoo.test
import pytest
from pettingzoo import AECEnv, ParallelEnv
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test

import flockzoo
from flockzoo import flock_v0
from flockzoo.envs.pettingzoo import FlockAECEnv, FlockParallelEnv

N = 9


@pytest.mark.slow
def test_module_passes_pettingzoo_tests():
    """api_test, parallel_api_test, max_cycles_test (which takes the module) and seed_test."""
    api_test(flock_v0.env(N, max_cycles=20), num_cycles=20)
    parallel_api_test(flock_v0.parallel_env(N, max_cycles=20), num_cycles=30)
    max_cycles_test(flock_v0)
    seed_test = getattr(pettingzoo.test, "seed_test", None)
    if seed_test is not None:  # pettingzoo 1.28 has it; not part of every release
        seed_test(functools.partial(flock_v0.env, N, max_cycles=15), num_cycles=15)
    pettingzoo.test.parallel_seed_test(
        functools.partial(flock_v0.parallel_env, N, max_cycles=15), num_cycles=15
    )


def test_env_raw_env_parallel_env_follow_pettingzoo_layout():
    raw = flock_v0.raw_env(N, "corridor", max_cycles=5)
    assert type(raw) is FlockAECEnv and isinstance(raw, AECEnv)
    wrapped = flock_v0.env(N, "corridor", max_cycles=5)
    assert isinstance(wrapped, AECEnv) and type(wrapped) is not FlockAECEnv
    assert type(wrapped.env) is FlockAECEnv  # one wrapper, PettingZoo's order enforcing
    assert type(wrapped.unwrapped) is FlockParallelEnv  # the converter's unwrapped is the core
    parallel = flock_v0.parallel_env(N, "corridor", max_cycles=5)
    assert type(parallel) is FlockParallelEnv and isinstance(parallel, ParallelEnv)
    for e in (raw, wrapped, parallel):
        assert e.metadata["name"] == "flock_v0" == flock_v0.__name__.rpartition(".")[2]
        assert e.possible_agents == [f"robot_{i}" for i in range(N)]
    assert set(flock_v0.__all__) == {"env", "parallel_env", "raw_env"}


def test_package_functions_are_the_default_versions_module_functions():
    from flockzoo import flock_v1

    assert flockzoo.parallel_env is flock_v1.parallel_env
    assert flockzoo.env is flock_v1.env
    assert "flock_v0" in dir(flockzoo)
    for module in (flock_v0, flock_v1):
        assert "Version history" in module.__doc__ and "heading_error_cos" in module.__doc__


@pytest.mark.parametrize("version", [0, 1])
def test_each_module_builds_its_version_and_refuses_another(version):
    import importlib

    module = importlib.import_module(f"flockzoo.flock_v{version}")
    env = module.parallel_env(N, max_cycles=3)
    assert env.core.config.version == version
    assert env.metadata["name"] == f"flock_v{version}"
    with pytest.raises(ValueError, match=f"flock_v{version} builds version {version}"):
        module.parallel_env(N, version=1 - version)


def test_module_reachable_after_plain_import_and_import_stays_light():
    """``import flockzoo; flockzoo.flock_v0.env()`` works, and importing does not pull in
    pettingzoo or torch until an env is made."""
    code = (
        "import sys, flockzoo\n"
        "heavy = sorted(m for m in ('pettingzoo', 'torch') if m in sys.modules)\n"
        "assert not heavy, heavy\n"
        "env = flockzoo.flock_v0.env(n_agents=9, max_cycles=3)\n"
        "env.reset(seed=0)\n"
        "print(env.metadata['name'])\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=120
    )
    assert out.stdout.strip() == "flock_v0"


def test_arguments_are_checked_like_the_adapter():
    with pytest.raises(TypeError, match="no_such_option"):
        flock_v0.raw_env(N, no_such_option=1)
    with pytest.raises(ValueError, match="render_mode"):
        flock_v0.env(N, render_mode="ascii")
