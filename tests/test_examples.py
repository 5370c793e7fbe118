"""Every ``examples/*.py`` runs to completion with ``--tiny`` and delivers what it promises.

Each example runs in its own subprocess (``python examples/X.py --tiny --out <tmp>``), as a user
would run it, so an example that only works when imported by pytest, or that leaves a window
open, fails here. Beyond the exit code, the test checks the files the example says it writes
and that the ``key=value`` metrics it prints are finite. An example whose optional dependency
is missing is skipped, not failed. The static checks (docstring, ``main``, README entry) cost
no subprocess.
"""

from __future__ import annotations

import ast
import importlib.util
import math
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

# slow: each example is a subprocess run: -m "not slow" deselects them, .ci/run runs them
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
EXAMPLES_DIR = REPO / "examples"
EXAMPLES = sorted(p.name for p in EXAMPLES_DIR.glob("*.py"))
TIMEOUT_S = 300
"""Per example; a tiny run takes 4-15 s on 2 idle cores, far more on a loaded machine."""

OPTIONAL_DEPENDENCY = {
    "benchmarl_experiment.py": ("benchmarl",),
    "agilerl_maddpg.py": ("agilerl",),
    "sb3_ppo.py": ("stable_baselines3", "supersuit", "rliable"),  # the sb3 extra
    "cleanrl_ppo.py": ("rliable",),  # the bench-stats extra (flockzoo.bench.score)
    "torchrl_ddpg.py": ("rliable",),  # the bench-stats extra (flockzoo.bench.score)
}
"""Examples that need packages flockzoo does not require: skipped when one is missing."""

EXTRA_ARGS = {"random_rollout.py": ["--render"]}
"""Flags beyond ``--tiny --out DIR`` (the GIF of random_rollout is opt-in)."""


@dataclass(frozen=True)
class Expect:
    """What a tiny run must leave behind: files under --out, finite printed metrics."""

    files: tuple[str, ...] = ()
    metrics: tuple[str, ...] = ()


EXPECT = {
    "random_rollout.py": Expect(
        files=("random_rollout.gif",),
        metrics=("mean_reward", "mean_alignment", "mean_polarization", "final_progress"),
    ),
    # boids reaches the corridor's goal within the tiny budget: navigation_time is not nan
    "boids_demo.py": Expect(
        files=("boids_demo.gif",), metrics=("navigation_time", "mean_alignment")
    ),
    "custom_scenario.py": Expect(
        files=("room.geojson", "room.png", "custom.png"),
        metrics=("success_rate", "navigation_time", "alignment"),
    ),
    "train_ddpg.py": Expect(
        files=(
            "ddpg_n9/config.json",
            "ddpg_n9/metrics.csv",
            "ddpg_n9/reward.png",
            "ddpg_n9/checkpoints/epoch_0001.pt",
        ),
        metrics=("reward", "q_value", "alignment"),
    ),
    "torchrl_pettingzoo_wrapper.py": Expect(
        files=("torchrl_ddpg_actor.pt",), metrics=("reward", "alignment")
    ),
    # written by another helper; its folder name is BenchMARL's, so only the metrics are checked
    "benchmarl_experiment.py": Expect(metrics=("reward", "alignment", "polarization")),
    # AgileRL pins tensordict 0.13 and lives in its own venv (docs/getting-started.md): skipped here
    "agilerl_maddpg.py": Expect(
        files=("agilerl_maddpg.pt",),
        metrics=("episode_return", "success_rate", "alignment", "collisions_per_robot_minute"),
    ),
    # a tiny run learns nothing: no episode arrives, so time_to_goal is NaN and not checked
    "sb3_ppo.py": Expect(files=("sb3_ppo.zip",), metrics=("score", "success", "time_bound")),
    "cleanrl_ppo.py": Expect(
        files=("cleanrl_ppo.pt",), metrics=("score", "success", "time_bound", "value_loss")
    ),
    "torchrl_ddpg.py": Expect(
        files=("torchrl_ddpg_actor.pt",),
        metrics=("score", "success", "time_bound", "critic_loss", "actor_loss", "q_value"),
    ),
    "exported_policy_inference.py": Expect(
        files=("actor.pt2",), metrics=("mean_alignment", "us_per_step")
    ),
}


@dataclass(frozen=True)
class Run:
    """One finished example run."""

    out: Path
    stdout: str


def printed(stdout: str, key: str) -> list[float]:
    """Every value printed as ``key=value`` (key at a word start: ``alignment`` is not
    ``mean_alignment``)."""
    return [float(v) for v in re.findall(rf"(?:^|\s){re.escape(key)}=(\S+)", stdout, re.M)]


def run_example(name: str, out: Path, *extra: str) -> Run:
    """``python examples/<name> --tiny --out <out> ...`` from the repository root."""
    for module in OPTIONAL_DEPENDENCY.get(name, ()):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{name} needs {module!r} (not installed)")
    env = {
        **os.environ,
        "NUMBA_NUM_THREADS": "1",
        "OMP_NUM_THREADS": "1",
        "MPLBACKEND": "Agg",
    }
    cmd = [sys.executable, str(EXAMPLES_DIR / name), "--tiny", "--out", str(out), *extra]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, (
        f"{' '.join(cmd)} exited with {proc.returncode}\n"
        f"--- stdout ---\n{proc.stdout[-3000:]}\n--- stderr ---\n{proc.stderr[-3000:]}"
    )
    return Run(out, proc.stdout)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory):
    """Each example's tiny run, done once and shared by the tests that read it."""
    cache: dict[str, Run] = {}

    def get(name: str) -> Run:
        if name not in cache:
            out = tmp_path_factory.mktemp(Path(name).stem)
            cache[name] = run_example(name, out, *EXTRA_ARGS.get(name, []))
        return cache[name]

    return get


def test_examples_are_discovered() -> None:
    assert set(EXPECT) <= set(EXAMPLES), f"missing examples: {set(EXPECT) - set(EXAMPLES)}"


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_runs_tiny(name: str, runs) -> None:
    run = runs(name)
    assert run.stdout.strip(), f"{name} printed nothing"
    expect = EXPECT.get(name, Expect())
    for file in expect.files:
        path = run.out / file
        assert path.is_file() and path.stat().st_size > 0, f"{name} did not write {file}"
    for key in expect.metrics:
        values = printed(run.stdout, key)
        assert values, f"{name} printed no {key}=...\n{run.stdout[-2000:]}"
        assert all(math.isfinite(v) for v in values), f"{name}: {key}={values}"


def test_exported_policy_runs_without_training_code(runs, tmp_path: Path) -> None:
    """With --policy, the inference part loads the file with torch alone."""
    exported = runs("exported_policy_inference.py").out / "actor.pt2"
    run = run_example("exported_policy_inference.py", tmp_path, "--policy", str(exported))
    assert printed(run.stdout, "training_imported") == [0.0]
    assert not (tmp_path / "actor.pt2").exists(), "nothing is exported when --policy is given"


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_follows_the_convention(name: str) -> None:
    """Docstring with how to run it (--tiny included), main(argv=None), SystemExit(main())."""
    source = (EXAMPLES_DIR / name).read_text()
    tree = ast.parse(source)
    doc = ast.get_docstring(tree)
    assert doc and "--tiny" in doc, f"{name}: module docstring must say how to run it (--tiny)"
    mains = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "main"]
    assert mains, f"{name} has no main()"
    defaults = mains[0].args.defaults
    assert len(mains[0].args.args) == 1 and defaults and ast.literal_eval(defaults[0]) is None
    assert 'if __name__ == "__main__":\n    raise SystemExit(main())' in source
    for flag in ("--tiny", "--out"):  # an argparse flag, or a field of a tyro Args dataclass
        field = re.search(rf"^    {flag[2:]}: \w+ = ", source, re.M)
        assert f'"{flag}"' in source or field, f"{name} has no {flag} flag"


def test_readme_lists_every_example() -> None:
    readme = (EXAMPLES_DIR / "README.md").read_text()
    missing = [name for name in EXAMPLES if name not in readme]
    assert not missing, f"examples/README.md does not list {missing}"
