"""The one Policy / PolicyFactory definition (flockzoo/policy.py) and what satisfies it."""

from __future__ import annotations

import importlib
import textwrap

import numpy as np
import pytest
import torch

from flockzoo import policy, pretrained
from flockzoo.baselines import make_policy, policy_factory
from flockzoo.config import FlockConfig
from flockzoo.task import ObservationLayout


def test_every_old_import_path_names_the_one_definition():
    for name in ("flockzoo.evaluation", "flockzoo.evaluation.episodes"):
        assert importlib.import_module(name).Policy is policy.Policy, name
    for name in ("flockzoo.evaluation", "flockzoo.evaluation.cells", "flockzoo.evaluation.sweep",
                 "flockzoo.baselines"):  # fmt: skip
        assert importlib.import_module(name).PolicyFactory is policy.PolicyFactory, name


@pytest.mark.parametrize(
    "make",
    [
        lambda: make_policy("boids", FlockConfig()),
        lambda: policy_factory("vicsek")(FlockConfig(), 3),
        lambda: pretrained.load("flock_n9"),
    ],
    ids=["scripted", "factory", "pretrained"],
)
def test_policies_give_back_the_kind_they_are_given(make):
    """What the overloads of ScriptedPolicy / PretrainedPolicy.__call__ promise: a tensor for
    a tensor (the Policy protocol), a numpy array for a numpy array (the PettingZoo env)."""
    act = make()
    obs = torch.rand(2, 9, ObservationLayout(36).size, generator=torch.Generator().manual_seed(0))
    state = torch.zeros(2, 3, 3, 3)
    out = act(obs, state)
    assert isinstance(out, torch.Tensor) and out.shape == (2, 9, 2)
    out_np = act(obs[0].numpy())
    assert isinstance(out_np, np.ndarray) and out_np.shape == (9, 2)


@pytest.mark.slow
def test_the_type_checker_accepts_policies_and_refuses_a_wrong_one(tmp_path):
    """A user's plain function, a scripted and a shipped policy type-check as a Policy; a
    function with the wrong signature is refused where it is passed."""
    api = pytest.importorskip("mypy.api")
    source = tmp_path / "use_policy.py"
    source.write_text(
        textwrap.dedent(
            """
            import numpy as np
            import torch

            from flockzoo import pretrained
            from flockzoo.baselines import make_policy
            from flockzoo.config import FlockConfig
            from flockzoo.evaluation import Policy, PolicyFactory, evaluate


            def mine(obs: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
                return torch.zeros(*obs.shape[:2], 2)


            def factory(config: FlockConfig, seed: int) -> Policy:
                return make_policy("vicsek", config, seed)


            def wrong(obs: np.ndarray) -> np.ndarray:
                return obs[..., :2]


            fine: list[Policy] = [mine, make_policy("boids"), pretrained.load("flock_n9")]
            made: PolicyFactory = factory
            evaluate(mine)
            evaluate(wrong)
            """
        )
    )
    stdout, _, status = api.run(
        [str(source), "--no-incremental", "--cache-dir", str(tmp_path / "cache"),
         "--config-file", "", "--follow-imports", "silent", "--ignore-missing-imports"]
    )  # fmt: skip
    errors = [line for line in stdout.splitlines() if ": error:" in line]
    assert status == 1 and len(errors) == 1, stdout
    assert 'Argument 1 to "evaluate" has incompatible type' in errors[0], stdout
    assert (
        f"{source.name}:{source.read_text().splitlines().index('evaluate(wrong)') + 1}:"
        in (errors[0])
    ), stdout
