"""The one door to Ray: import it on demand and attach to a cluster for the length of a job.

Ray is an optional dependency (`pip install "flockzoo[distributed]"`) used by
`flockzoo train --ray-address` ([`flockzoo.training.distributed`][flockzoo.training.distributed])
and `flockzoo sweep --ray-address`
([`flockzoo.evaluation.distributed`][flockzoo.evaluation.distributed]). Nothing here imports Ray at
module level, so flockzoo without an address never starts or joins a Ray runtime. (TorchRL itself
imports the `ray` package when it is installed; that loads code, it starts nothing.)
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from types import ModuleType

from flockzoo._extras import install_command


def require_ray() -> ModuleType:
    """The `ray` module, or an ImportError that says how to install it."""
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            f"--ray-address needs Ray, which is not installed: {install_command('distributed')}"
        ) from error
    return ray


@contextmanager
def ray_session(address: str) -> Iterator[ModuleType]:
    """Attach this process to Ray at `address` while the block runs, then detach.

    `address` is what `ray.init` takes: `"auto"` (the cluster that `ray start` runs on
    this node), `"HOST:PORT"` (a head node's GCS address), `"ray://HOST:10001"` (Ray
    Client) or `"local"` (start a private single-machine instance, no dashboard). A process
    that is already connected (`ray.init` was called, e.g. by a test or a notebook) keeps
    its connection: the address is not consulted and the block does not disconnect it.
    Detaching never stops a cluster that was started with `ray start`.
    """
    ray = require_ray()
    if ray.is_initialized():
        yield ray
        return
    options = {"include_dashboard": False} if address == "local" else {}
    try:
        # actors' stdout stays in the cluster's logs (/tmp/ray/session_latest/logs): TorchRL's
        # collectors print their whole repr there; errors still come back as exceptions
        ray.init(address=address, log_to_driver=False, **options)
    except ConnectionError as error:
        raise ConnectionError(
            f"could not attach to Ray at {address!r} (is `ray start --head` running there?): "
            f"{error}"
        ) from error
    try:
        yield ray
    finally:
        ray.shutdown()
