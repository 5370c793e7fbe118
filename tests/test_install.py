"""``pip install flockzoo`` without extras gives what pyproject.toml says it gives.

The base install has no TorchRL and no tensordict (they are the ``train`` extra, so that
libraries pinning another tensordict, such as AgileRL, can use the env). Each behaviour test
runs a fresh interpreter in which ``import torchrl`` and ``import tensordict`` fail as they do
where the packages are absent (a meta-path finder placed first), then uses flockzoo the way a
user of the base install would: the PettingZoo env, the batched core, the baselines, the CLI's
scripted evaluation, sweep and render (each CLI call builds the whole parser, ``train`` flags
included, so the config imports without TorchRL too). What needs TorchRL must fail with the
install command.

``.ci/run`` checks the real thing as well: it builds the wheel, installs it without extras in
a fresh virtual environment and smoke-tests it outside the source tree.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent

WITHOUT_TRAIN_EXTRA = textwrap.dedent(
    """
    import importlib.abc
    import sys

    class _Absent(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.partition(".")[0] in ("torchrl", "tensordict"):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None

    sys.meta_path.insert(0, _Absent())
    """
)
"""Prepended to every script: from here on, TorchRL and tensordict are not installed."""


def run_without_train_extra(body: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """Run ``body`` in a fresh interpreter without TorchRL/tensordict; it must exit 0."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        "NUMBA_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MPLBACKEND": "Agg",
    }
    script = WITHOUT_TRAIN_EXTRA + textwrap.dedent(body)
    proc = subprocess.run(
        [sys.executable, "-c", script],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, f"--- stdout ---\n{proc.stdout}\n--- stderr ---\n{proc.stderr}"
    return proc


def test_base_install_runs_envs_baselines_and_scripted_cli(tmp_path: Path) -> None:
    proc = run_without_train_extra(
        """
        import json
        import sys

        import numpy as np
        import torch
        from pettingzoo.test import parallel_api_test

        import flockzoo
        from flockzoo.baselines import make_policy
        from flockzoo.batched import BatchedFlock
        from flockzoo.cli import main

        parallel_api_test(flockzoo.parallel_env(n_agents=9, max_cycles=20), num_cycles=20)

        env = flockzoo.parallel_env(n_agents=9, max_cycles=10)
        policy = make_policy("boids", env.config)
        observations, _ = env.reset(seed=0)
        steps = 0
        while env.agents:
            stacked = np.stack([observations[a] for a in env.agents])
            actions = dict(zip(env.agents, policy(stacked), strict=True))
            observations, rewards, _, _, _ = env.step(actions)
            steps += 1
        core = BatchedFlock(num_envs=2, n_agents=9, max_cycles=10)
        core.reset(seed=0)
        batched_reward = core.step(torch.zeros(2, 9, 2))[1]

        assert main(["evaluate", "--policy", "boids", "--episodes", "1", "--agents", "9",
                     "--max-cycles", "20"]) == 0
        assert main(["sweep", "--policies", "boids", "zero", "--agents", "9", "--seeds", "0",
                     "--episodes", "1", "--max-cycles", "20", "--no-plots", "--no-media",
                     "--out", "sweep"]) == 0
        assert main(["render", "--policy", "boids", "--agents", "9", "--max-cycles", "20",
                     "--out", "episode.gif"]) == 0
        print("RESULT " + json.dumps({
            "steps": steps,
            "rewards_finite": bool(np.isfinite(list(rewards.values())).all()),
            "batched_shape": list(batched_reward.shape),
            "loaded": sorted(m for m in sys.modules if m.partition(".")[0]
                             in ("torchrl", "tensordict")),
        }))
        """,
        cwd=tmp_path,
    )
    result = json.loads(proc.stdout.rsplit("RESULT ", 1)[1])
    assert result == {
        "steps": 10,
        "rewards_finite": True,
        "batched_shape": [2, 9],
        "loaded": [],
    }
    assert "| boids on open, n=9 |" in proc.stdout  # the evaluate table
    assert "success_rate" in proc.stdout
    assert (tmp_path / "episode.gif").stat().st_size > 0
    assert any((tmp_path / "sweep").iterdir()), "the sweep wrote nothing"


def test_torchrl_features_fail_with_the_install_command(tmp_path: Path) -> None:
    proc = run_without_train_extra(
        """
        import importlib
        import json

        failures = {}
        for module in ("flockzoo.envs.torchrl", "flockzoo.models", "flockzoo.training.policy",
                       "flockzoo.training.builders"):
            try:
                importlib.import_module(module)
            except ImportError as error:
                failures[module] = str(error)
        try:
            from flockzoo.training import train  # noqa: F401
        except ImportError as error:
            failures["flockzoo.training.train"] = str(error)
        import contextlib
        import io

        from flockzoo.cli import main
        stderr = io.StringIO()
        with contextlib.redirect_stderr(stderr):
            code = main(["train", "--agents", "9", "--epochs", "1", "--out", "run"])
        # the CLI prints flockzoo's own errors as one line and exits 2
        lines = stderr.getvalue().strip().splitlines()
        if code == 2 and len(lines) == 1:
            failures["flockzoo train"] = lines[0]
        print("RESULT " + json.dumps(failures))
        """,
        cwd=tmp_path,
    )
    failures = json.loads(proc.stdout.rsplit("RESULT ", 1)[1])
    assert set(failures) == {
        "flockzoo.envs.torchrl",
        "flockzoo.models",
        "flockzoo.training.policy",
        "flockzoo.training.builders",
        "flockzoo.training.train",
        "flockzoo train",
    }
    for what, message in failures.items():
        assert f'pip install -e "{REPO}[train]"' in message, f"{what}: {message}"  # a checkout
        assert "No module named" in message, f"{what} hides the original error: {message}"
    assert failures["flockzoo.envs.torchrl"].startswith("flockzoo.envs.torchrl")
    assert not (tmp_path / "run").exists(), "flockzoo train wrote a run before failing"


def test_pyproject_keeps_torchrl_out_of_the_base_install() -> None:
    """The base dependencies name neither package, ``train`` bounds what this env runs, and the
    ``dev`` extra (what CI installs for the tests) pulls ``train``."""
    tomllib = pytest.importorskip("tomllib")
    from importlib.metadata import version

    from packaging.requirements import Requirement

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    base = {Requirement(r).name for r in project["dependencies"]}
    assert not base & {"torchrl", "tensordict"}
    extras = project["optional-dependencies"]
    assert "flockzoo[train]" in extras["dev"]
    train = {r.name: r for r in map(Requirement, extras["train"])}
    assert set(train) == {"torchrl", "tensordict"}
    for name, requirement in train.items():
        assert requirement.specifier.contains(version(name)), (
            f"{name} {version(name)} is installed but the train extra says {requirement}"
        )
        assert any(spec.operator == "<" for spec in requirement.specifier), (
            f"{requirement} has no upper bound"
        )


def test_install_hints_fit_an_installed_package_and_a_checkout(tmp_path, monkeypatch):
    from flockzoo import _extras

    assert _extras.source_checkout() == REPO  # this test suite runs from a checkout
    monkeypatch.chdir(REPO)
    assert _extras.install_command("train") == 'pip install -e ".[train]"'
    monkeypatch.chdir(tmp_path)
    assert _extras.install_command("render") == f'pip install -e "{REPO}[render]"'
    monkeypatch.setattr(_extras, "source_checkout", lambda: None)  # site-packages/flockzoo
    assert _extras.install_command("train") == 'pip install "flockzoo[train]"'
    error = _extras.missing_train_extra("flockzoo.models", ImportError("no", name="torchrl"))
    assert 'pip install "flockzoo[train]"' in str(error)
