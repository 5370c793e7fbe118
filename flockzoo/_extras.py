"""Optional dependencies: what the base install leaves out and the error that says so.

`pip install flockzoo` gives the environments (PettingZoo and
[`BatchedFlock`][flockzoo.batched.BatchedFlock]), the scripted baselines, evaluation, sweeps, tuning
and rendering: none of them imports TorchRL or tensordict. The TorchRL env
([`flockzoo.envs.torchrl`][flockzoo.envs.torchrl]), the models, the DDPG pipeline
([`flockzoo.training`][flockzoo.training]) and `flockzoo train` need the `train` extra; each of
those modules imports TorchRL inside `try` and turns a failure into `missing_train_extra`.
"""

from __future__ import annotations

TRAIN_INSTALL = 'pip install "flockzoo[train]"'
"""The command that adds TorchRL and tensordict at the versions flockzoo is tested with."""


def missing_train_extra(module: str, error: ImportError) -> ImportError:
    """The `ImportError` a TorchRL-needing `module` raises when TorchRL cannot be imported.

    It names the module, the package that failed (`error.name`) and the install command,
    and keeps the original error's text, so a broken install (a TorchRL that does not match
    the installed torch) still shows its cause.
    """
    missing = error.name or "torchrl/tensordict"
    return ImportError(
        f"{module} needs TorchRL and tensordict (the 'train' extra), and importing "
        f"{missing!r} failed: {error}. Install them with: {TRAIN_INSTALL}",
        name=error.name,
    )
