"""Fixtures shared by test modules in several folders."""

from __future__ import annotations

import pytest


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
