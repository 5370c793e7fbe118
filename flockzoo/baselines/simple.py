"""The reference points: wild motion alone, pure path following, random actions, and standing
still facing the path (the behaviour a reward must not pay for)."""

from __future__ import annotations

from flockzoo.baselines._arrays import Array, Generator, as_rows, uniform
from flockzoo.baselines.perception import SensingLike, as_sensing, path_tangent


def zero_policy(obs: Array, layout: SensingLike = None) -> Array:
    """Wild motion alone: the paper's no-learning dynamics (action 0).

    The robot keeps the cruise speed, bounces off contacts in a random new direction and
    follows only the env's linear neighbour law (`docs/environment.md`).
    """
    return obs[..., :2] * 0


def path_follower(obs: Array, layout: SensingLike = None, gain: float = 1.0) -> Array:
    """Drive along the path tangent: the path direction written in the body frame.

    With heading error e = theta - phi the path direction in the robot's frame is
    (cos e, -sin e); the action asks for full speed that way (times `gain`). No neighbour
    term: whatever keeps the robots apart is the env's neighbour law and wild motion.
    """
    sensing = as_sensing(layout)
    rows, back = as_rows(obs, sensing.layout.size)
    return back((gain * path_tangent(rows, sensing)).clamp(-1.0, 1.0))


def random_policy(
    obs: Array, layout: SensingLike = None, *, generator: Generator, scale: float = 1.0
) -> Array:
    """Independent uniform actions in [-scale, scale]^2 per robot, from `generator`.

    A floor for every other policy: what acting without looking achieves. Only the shape of
    `obs` is used.
    """
    sensing = as_sensing(layout)
    rows, back = as_rows(obs, sensing.layout.size)
    u = uniform(2 * rows.shape[0], generator, rows).reshape(-1, 2)
    return back((scale * (2.0 * u - 1.0)).clamp(-1.0, 1.0))


def align_in_place(obs: Array, layout: SensingLike = None, speed: float = 0.1) -> Array:
    """Turn onto the path tangent and stop: the reward audit's "aligned but going nowhere".

    The action cancels the cruise speed (`a_x = -cruise / v_max`) and asks for `speed` x
    v_max along the path tangent. The heading controller turns toward the desired direction
    whatever its length, so the robot faces the path while it drives at about `speed` x v_max
    (the env's neighbour law adds its own push until the spacing settles): about as slowly as
    the dynamics allow while the tangent still outweighs the neighbour term in the steering
    (docs/environment.md, reward audit). A reward that pays this as much as reaching the goal
    can be won standing still.
    """
    sensing = as_sensing(layout)
    rows, back = as_rows(obs, sensing.layout.size)
    action = speed * path_tangent(rows, sensing)
    action[:, 0] -= sensing.cruise_speed / sensing.max_speed
    return back(action.clamp(-1.0, 1.0))
