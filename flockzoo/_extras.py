"""Optional dependencies: what the base install leaves out and the error that says so.

`pip install flockzoo` gives the environments (PettingZoo and
[`BatchedFlock`][flockzoo.batched.BatchedFlock]), the scripted baselines, evaluation, sweeps, tuning
and rendering: none of them imports TorchRL or tensordict. The TorchRL env
([`flockzoo.envs.torchrl`][flockzoo.envs.torchrl]), the models, the DDPG pipeline
([`flockzoo.training`][flockzoo.training]) and `flockzoo train` need the `train` extra; each of
those modules imports TorchRL inside `try` and turns a failure into `missing_train_extra`.
"""

from __future__ import annotations

import os
from pathlib import Path


def source_checkout() -> Path | None:
    """The source checkout this flockzoo is imported from (the package's parent folder holds
    pyproject.toml, as in a clone or an editable install), or None for an installed package."""
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


def install_command(extra: str) -> str:
    """The pip command that adds the optional dependencies `extra` where this flockzoo is:
    `pip install "flockzoo[EXTRA]"` for an installed package; for a source checkout
    `pip install -e ".[EXTRA]"` run in it (or `pip install -e "CHECKOUT[EXTRA]"` from
    elsewhere), since the released package's extra would install a second flockzoo from PyPI
    beside the checkout, or fail for one that is not released. Every install hint of flockzoo
    is built here."""
    root = source_checkout()
    if root is None:
        return f'pip install "flockzoo[{extra}]"'
    here = Path(os.getcwd()).resolve() == root
    return f'pip install -e "{"." if here else root}[{extra}]"'


def missing_train_extra(module: str, error: ImportError) -> ImportError:
    """The `ImportError` a TorchRL-needing `module` raises when TorchRL cannot be imported.

    It names the module, the package that failed (`error.name`) and the install command,
    and keeps the original error's text, so a broken install (a TorchRL that does not match
    the installed torch) still shows its cause.
    """
    missing = error.name or "torchrl/tensordict"
    return ImportError(
        f"{module} needs TorchRL and tensordict (the 'train' extra), and importing "
        f"{missing!r} failed: {error}. Install them with: {install_command('train')}",
        name=error.name,
    )
