"""The world action frame (the paper's CNN actor emits world-frame velocities) is the body frame
turned by the robot's heading: the same motion either way."""

from __future__ import annotations

import pytest
import torch

from flockzoo.batched import BatchedFlock


@pytest.mark.parametrize("backend", ["numba", "torch"])
def test_world_frame_action_moves_robots_like_the_rotated_body_frame_action(backend) -> None:
    body = BatchedFlock(num_envs=2, n_agents=9, scenario="corridor", backend=backend)
    world = BatchedFlock(
        num_envs=2, n_agents=9, scenario="corridor", backend=backend, action_frame="world"
    )
    body.reset(seed=3)
    world.reset(seed=3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        a_body = torch.rand((2, 9, 2), generator=gen) * 1.4 - 0.7
        theta = world.world.theta
        cos, sin = torch.cos(theta), torch.sin(theta)
        a_world = torch.stack(
            (
                cos * a_body[..., 0] - sin * a_body[..., 1],
                sin * a_body[..., 0] + cos * a_body[..., 1],
            ),
            dim=-1,
        )
        body.step(a_body)
        world.step(a_world)
        torch.testing.assert_close(world.world.pos, body.world.pos, atol=1e-5, rtol=0)
    assert float(body.world.pos.sub(body.world.pos[:, :1]).abs().sum()) > 0


def test_world_frame_forward_along_the_open_path_reaches_the_goal() -> None:
    """On `open` the path runs along +x: a constant world action (1, 0) flies the flock there."""
    core = BatchedFlock(num_envs=1, n_agents=9, scenario="open", action_frame="world")
    core.reset(seed=0)
    action = torch.zeros(1, 9, 2)
    action[..., 0] = 1.0
    for _ in range(1000):
        step = core.step(action)
        if bool(step.terminated[0]):
            break
    assert bool(step.terminated[0]), "a flock told to fly +x never reached the goal of open"


@pytest.mark.parametrize(
    ("value", "error"), [("up", ValueError), (1, TypeError), (None, TypeError)]
)
def test_action_frame_is_checked(value, error) -> None:
    with pytest.raises(error, match="action_frame"):
        BatchedFlock(n_agents=9, action_frame=value)
