"""Fixtures shared by test modules in several folders."""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

# The suite is deterministic: hypothesis draws the same examples on every run (a CI failure is
# reproducible by rerunning it). HYPOTHESIS_PROFILE=explore draws fresh examples each run, for
# a local search beyond the fixed ones.
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

# backend="auto" is numba whatever numba's cache holds (compiling in the foreground where it is
# cold), so that a test runs the same backend on a fresh CI runner and on a warm machine, and
# no test, nor a process a test starts, launches a background cache warm-up
# (flockzoo.sim._warm); the tests of that behaviour set the mode they test.
os.environ["FLOCKZOO_COLD_START"] = "compile"


@pytest.fixture(scope="module")
def local_ray():
    """A private Ray instance on this machine (loopback, 2 CPUs), shut down afterwards."""
    ray = pytest.importorskip(
        "ray", reason='needs the distributed extra: pip install ".[distributed]"'
    )
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        _node_ip_address="127.0.0.1",
    )
    yield ray
    ray.shutdown()


@pytest.fixture(autouse=True)
def _every_core_free(monkeypatch):
    """Tests see every allowed core as free, so that the kernels' thread choice
    (`flockzoo.sim._parallel.free_cores`) does not depend on what else the machine runs:
    a test of the parallel builds must run them on a loaded CI machine too. The tests of
    `free_cores` itself call the function they keep from import time."""
    from flockzoo.sim import _parallel

    cores = float(len(_parallel._allowed_cores()))
    monkeypatch.setattr(_parallel, "free_cores", lambda: cores)
