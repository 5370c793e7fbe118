"""Physics invariants of the batched core, as properties over scenarios, seeds and actions."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import shapely
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockzoo import scenarios, task
from flockzoo.batched import INFO_KEYS, BatchedFlock

N = 9


@functools.cache
def flock(scenario: str, backend: str = "auto") -> BatchedFlock:
    return BatchedFlock(
        num_envs=3, n_agents=N, scenario=scenario, backend=backend, max_cycles=10**6
    )


def check_invariants(core: BatchedFlock, obs: torch.Tensor) -> None:
    r = core.config.robot_radius
    pos = core.world.pos.double().numpy()
    d = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1)
    d[:, np.arange(N), np.arange(N)] = np.inf
    assert d.min() >= 2 * r - 1e-4, "robots overlap"
    # every robot disc lies in free space (inside the arena, outside every obstacle)
    inner = core.scenario.free_space.buffer(-(r - 1e-3))
    assert shapely.contains_xy(inner, pos[..., 0].ravel(), pos[..., 1].ravel()).all()
    lidar = core.world.lidar().numpy()
    c = core.config
    assert (lidar >= c.lidar_range_min - 1e-6).all() and (lidar <= c.lidar_range_max + 1e-6).all()
    assert torch.isfinite(obs).all() and torch.isfinite(core.state()).all()


ACTIONS = st.sampled_from(["random", "extreme", "zero", "spin", "full"])


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenario=st.sampled_from(scenarios.names()), seed=st.integers(0, 10**6), mode=ACTIONS)
def test_invariants_hold_under_random_and_extreme_actions(scenario, seed, mode):
    core = flock(scenario)
    obs = core.reset(seed=seed)
    check_invariants(core, obs)
    rng = np.random.default_rng(seed)
    shape = (core.num_envs, N, 2)
    make_action = {
        "random": lambda: rng.uniform(-1, 1, shape),
        "extreme": lambda: rng.choice([-1.0, 1.0], shape),
        "zero": lambda: np.zeros(shape),
        "spin": lambda: np.broadcast_to([0.0, 1.0], shape),
        "full": lambda: np.broadcast_to([1.0, 0.0], shape),
    }[mode]
    for _ in range(60):
        action = make_action()
        result = core.step(torch.as_tensor(action, dtype=torch.float32))
    check_invariants(core, result.obs)
    assert set(INFO_KEYS) <= set(result.info)
    assert result.reward.shape == (core.num_envs, N)
    assert (result.reward <= core.config.reward_max).all()  # max_cycles 10**6: goal not reached


@pytest.mark.parametrize("scenario", ["obstacles", "corridor"])
@pytest.mark.parametrize(
    "options",
    [
        {"version": 0},
        {"version": 0, "per_agent_reward": True},
        {"version": 0, "lidar_noise_std": 0.05, "lidar_dropout": 0.1},
        {"version": 0, "reward_progress": 2.0},
        {"version": 0, "reward_contact": 3.0},
        {"version": 0, "reward_contact": 3.0, "per_agent_reward": True},
        {"version": 0, "reward_speed": 0.0, "per_agent_reward": True},
        {"version": 0, "reward_speed": 45.0, "reward_goal": 0.0},
        {"version": 0, "path_lookahead": 2.5},
        {"version": 0, "path_lookahead": 60.0},  # beyond the goal from the start
        {},
        {"per_agent_reward": True},
        {"lidar_noise_std": 0.05, "lidar_dropout": 0.1},
        {"reward_contact": 3.0, "per_agent_reward": True},
        {"reward_speed": 0.0, "per_agent_reward": True},
        {"path_lookahead": 2.5},
        {"path_lookahead": 60.0},
    ],
)
def test_compiled_step_matches_torch_step(scenario, options):
    """The numba backend (compiled physics and task kernels) against the torch definition,
    for flock_v0 and flock_v1 (the default)."""

    def make(backend):
        return BatchedFlock(
            num_envs=2,
            n_agents=N,
            scenario=scenario,
            backend=backend,
            dtype=torch.float64,
            max_cycles=25,
            **options,
        )

    a, b = make("numba"), make("torch")
    torch.testing.assert_close(a.reset(seed=5), b.reset(seed=5))
    gen = torch.Generator().manual_seed(0)
    for _ in range(40):
        action = torch.rand((2, N, 2), generator=gen, dtype=torch.float64) * 2 - 1
        ra, rb = a.step(action), b.step(action)
        torch.testing.assert_close(ra.obs, rb.obs, atol=1e-6, rtol=1e-6)
        torch.testing.assert_close(ra.reward, rb.reward, atol=1e-6, rtol=1e-9)
        torch.testing.assert_close(ra.info_table, rb.info_table, atol=1e-9, rtol=1e-9)
        assert torch.equal(ra.terminated, rb.terminated)
        assert torch.equal(ra.truncated, rb.truncated)


def test_task_step_on_threads_matches_one_thread(monkeypatch):
    """Large batches spread the compiled task step over numba's threads (worlds in chunks):
    the results must be those of the serial kernel, bit for bit, world by world."""
    import numba

    from flockzoo.sim import _task_kernels

    if numba.get_num_threads() < 2:
        pytest.skip("one numba thread: the parallel task kernel never runs")
    calls = []
    original = _task_kernels.task_step_parallel
    monkeypatch.setattr(
        _task_kernels, "task_step_parallel", lambda *a: calls.append(a[-1]) or original(*a)
    )

    def run(min_robots):
        monkeypatch.setattr(_task_kernels, "PARALLEL_MIN_ROBOTS", min_robots)
        core = BatchedFlock(
            version=0,
            num_envs=5,
            n_agents=N,
            scenario="corridor",
            max_cycles=30,
            reward_progress=0.5,
        )
        core.reset(seed=3)
        gen = torch.Generator().manual_seed(1)
        steps = []
        for _ in range(35):
            out = core.step(torch.rand((5, N, 2), generator=gen) * 2 - 1)
            steps.append([x.clone() for x in (out.obs, out.reward, out.info_table)])
            steps[-1] += [out.terminated.clone(), out.truncated.clone()]
        return steps

    serial = run(10**9)
    assert not calls
    parallel = run(1)
    assert calls  # the threaded kernel ran
    for got, want in zip(parallel, serial, strict=True):
        for x, y in zip(got, want, strict=True):
            assert torch.equal(x, y)


def test_partial_reset_only_touches_masked_worlds():
    core = BatchedFlock(num_envs=3, n_agents=N, max_cycles=10**6)
    core.reset(seed=0)
    for _ in range(5):
        core.step(torch.zeros((3, N, 2)))
    before = core.world.pos.clone()
    core.reset(mask=torch.tensor([False, True, False]))
    torch.testing.assert_close(core.world.pos[[0, 2]], before[[0, 2]])
    assert not torch.equal(core.world.pos[1], before[1])
    assert core.steps.tolist() == [5, 0, 5]


def test_truncation_at_max_cycles():
    core = BatchedFlock(num_envs=2, n_agents=N, max_cycles=3)
    core.reset(seed=0)
    flags = [core.step(torch.zeros((2, N, 2))).truncated.tolist() for _ in range(3)]
    assert flags == [[False, False], [False, False], [True, True]]


def test_goal_reached_terminates():
    core = BatchedFlock(num_envs=1, n_agents=N, max_cycles=10**6)
    core.reset(seed=0)
    goal = core.path.goal
    # move the flock onto the goal: a legal, non-overlapping layout around it
    offsets = torch.stack(torch.meshgrid(torch.arange(3.0), torch.arange(3.0), indexing="ij"), -1)
    poses = torch.zeros((1, N, 3))
    poses[0, :, :2] = goal + (offsets.reshape(-1, 2) - 1.0) * 0.3
    core.world.set_poses(poses)
    result = core.step(torch.zeros((1, N, 2)))
    assert bool(result.terminated[0]) and not bool(result.truncated[0])
    assert result.info["goal_reached"][0] == 1.0


def test_state_dtype_by_name_or_dtype_and_bad_ones_named():
    assert BatchedFlock(n_agents=N, dtype="float64").world.dtype == torch.float64
    assert BatchedFlock(n_agents=N, dtype=torch.float64).world.dtype == torch.float64
    for bad in ("float16", torch.int32, 3):
        with pytest.raises(ValueError, match=r"dtype must be torch\.float32 or torch\.float64"):
            BatchedFlock(n_agents=N, dtype=bad)


def test_bad_actions_raise():
    core = BatchedFlock(num_envs=2, n_agents=N)
    core.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        core.step(torch.zeros((2, N, 3)))
    bad = torch.zeros((2, N, 2))
    bad[1, 4, 0] = float("nan")
    with pytest.raises(ValueError, match="world 1, robot 4"):
        core.step(bad)


EXAMPLE = Path(__file__).parents[1] / "examples" / "scenarios" / "custom.geojson"


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_agents": 0}, "n_agents"),
        ({"num_envs": 0}, "num_envs"),
        ({"n_agents": 500, "scenario": EXAMPLE}, "500"),
    ],
)
def test_impossible_population_raises(kwargs, message):
    with pytest.raises(ValueError, match=message):
        BatchedFlock(**kwargs)


def test_the_slow_loop_step_is_no_backend():
    """The loop step is the tests' oracle (tests/sim/dynamics_oracle.py), not an option."""
    with pytest.raises(ValueError, match=r"unknown simulation backend 'reference'.*'numba'"):
        BatchedFlock(n_agents=9, backend="reference")


def test_progress_reward_pays_for_moving_along_the_path():
    plain = BatchedFlock(version=0, num_envs=1, n_agents=N, max_cycles=10**6)
    paid = BatchedFlock(version=0, num_envs=1, n_agents=N, max_cycles=10**6, reward_progress=1.0)
    plain.reset(seed=0)
    paid.reset(seed=0)
    poses = torch.zeros((1, N, 3))
    poses[0, :, :2] = paid.world.pos[0]  # everybody heads straight down the open path (+x)
    plain.world.set_poses(poses)
    paid.world.set_poses(poses)
    forward = torch.tensor([1.0, 0.0]).expand(1, N, 2)
    for _ in range(5):
        a, b = plain.step(forward), paid.step(forward)
    bonus = b.reward - a.reward
    assert torch.allclose(bonus, bonus[0, 0]) and 0.9 < float(bonus[0, 0]) <= 1.0 + 1e-5


@pytest.mark.parametrize("per_agent", [False, True])
def test_contact_reward_charges_robots_in_contact(per_agent):
    """Same world, same actions: the penalized reward is lower exactly where robots touch."""
    plain = BatchedFlock(
        version=0, num_envs=2, n_agents=N, max_cycles=10**6, per_agent_reward=per_agent
    )
    charged = BatchedFlock(
        version=0,
        num_envs=2,
        n_agents=N,
        max_cycles=10**6,
        per_agent_reward=per_agent,
        reward_contact=2.0,
    )
    plain.reset(seed=3)
    charged.reset(seed=3)
    gen = torch.Generator().manual_seed(1)
    touched = 0
    for _ in range(80):
        action = torch.rand((2, N, 2), generator=gen) * 2 - 1
        a, b = plain.step(action), charged.step(action)
        contact = (charged.world.robot_contact | charged.world.wall_contact).float()
        expected = contact if per_agent else contact.mean(-1, keepdim=True).expand_as(contact)
        torch.testing.assert_close(a.reward - b.reward, 2.0 * expected)
        touched += int(contact.sum())
    assert touched > 0  # the check above saw contacts, not only zeros


def place_on_goal(core: BatchedFlock) -> None:
    """Move every world's flock onto the goal: a legal, non-overlapping 3 x 3 block."""
    offsets = torch.stack(torch.meshgrid(torch.arange(3.0), torch.arange(3.0), indexing="ij"), -1)
    poses = torch.zeros((core.num_envs, N, 3), dtype=core.world.dtype)
    poses[:, :, :2] = core.path.goal + (offsets.reshape(-1, 2) - 1.0) * 0.3
    core.world.set_poses(poses)


@pytest.mark.parametrize("backend", ["numba", "torch"])
@pytest.mark.parametrize("per_agent", [False, True])
def test_arrival_bonus_pays_the_cap_for_every_step_saved(backend, per_agent):
    """The step that reaches the goal adds reward_goal * R_max * (max_cycles - t), t = steps."""

    def make(**options):
        core = BatchedFlock(
            version=0,
            num_envs=2,
            n_agents=N,
            max_cycles=50,
            backend=backend,
            dtype=torch.float64,
            per_agent_reward=per_agent,
            **options,
        )
        core.reset(seed=0)
        return core

    plain, paid, half = make(reward_goal=0.0), make(), make(reward_goal=0.5)
    for _ in range(7):
        for core in (plain, paid, half):
            core.step(torch.zeros((2, N, 2), dtype=torch.float64))
    for core in (plain, paid, half):
        place_on_goal(core)
    zero = torch.zeros((2, N, 2), dtype=torch.float64)
    a, b, c = (core.step(zero) for core in (plain, paid, half))
    assert b.terminated.all() and a.terminated.all()
    cap = paid.config.reward_max
    saved = cap * (50 - 8.0)  # R_max for each of the 42 steps the flock saved
    torch.testing.assert_close(b.reward - a.reward, torch.full_like(b.reward, saved))
    torch.testing.assert_close(c.reward - a.reward, torch.full_like(c.reward, 0.5 * saved))


coordinate = st.floats(0.0, 1.0, allow_nan=False)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    cells=st.lists(st.tuples(coordinate, coordinate), min_size=N, max_size=N),
    headings=st.lists(st.floats(-4.0, 4.0), min_size=N, max_size=N),
    actions=st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), min_size=N, max_size=N),
    steps=st.integers(1, 6),
    per_agent=st.booleans(),
    goal=st.booleans(),
    version=st.sampled_from([0, 1]),
)
def test_reward_stays_in_its_range_for_any_state(
    cells, headings, actions, steps, per_agent, goal, version
):
    """flock_v0: R in [R0 - w_v, R_max] (+ the arrival bonus on arrival); flock_v1: every step
    in task.reward_v1_range (no bonus); finite, for both backends, from any positions
    (overlapping too), headings, driven speeds and actions."""
    results = []
    for backend in ("numba", "torch"):
        core = flock_for_range(backend, per_agent, version)
        core.reset(seed=0)
        minx, miny, maxx, maxy = core.scenario.bounds
        r = core.config.robot_radius
        xy = torch.tensor(cells, dtype=torch.float64)
        poses = torch.zeros((1, N, 3), dtype=torch.float64)
        poses[0, :, 0] = minx + r + xy[:, 0] * (maxx - minx - 2 * r)
        poses[0, :, 1] = miny + r + xy[:, 1] * (maxy - miny - 2 * r)
        poses[0, :, 2] = torch.tensor(headings, dtype=torch.float64)
        core.world.set_poses(poses)
        if goal:
            place_on_goal(core)
        action = torch.tensor([actions], dtype=torch.float64)
        for _ in range(steps):
            result = core.step(action)
        c = core.config
        assert torch.isfinite(result.reward).all()
        if version == 1:
            low, high = task.reward_v1_range(c)
            assert (result.reward >= low - 1e-9).all()
            assert (result.reward <= high + 1e-9).all()
            results.append(result)
            continue
        bonus = task.goal_bonus(result.terminated, core.steps, c).unsqueeze(-1)
        base = result.reward - bonus
        assert torch.isfinite(result.reward).all()
        assert (base >= c.reward_r0 - c.reward_speed - 1e-9).all()
        assert (base <= c.reward_max + 1e-9).all()
        results.append(result)
    # The backends agree on states the dynamics can reach, away from two knife edges where
    # rounding decides and the backends sum in different orders: overlapping robots (which no
    # step ever leaves behind), whose contact resolution may order a contact differently; and
    # a robot commanded straight backwards (a_y = 0, a_x < 0), which sits on the controller's
    # turn-around point: atan2(+-0, -x) = +-pi, so the sign of a rounding residue in its
    # neighbour pull picks the way it turns.
    # (place_on_goal's block never overlaps.)
    overlapping = not goal and not bool((torch.pdist(poses[0, :, :2]) > 2 * r + 1e-3).all())
    reversing = any(ax < 0.0 and abs(ay) < 1e-9 for ax, ay in actions)
    if not overlapping and not reversing:
        torch.testing.assert_close(results[0].reward, results[1].reward, atol=1e-6, rtol=1e-9)


@functools.cache
def flock_for_range(backend: str, per_agent: bool, version: int = 0) -> BatchedFlock:
    return BatchedFlock(
        version=version,
        num_envs=1,
        n_agents=N,
        scenario="open",
        backend=backend,
        dtype=torch.float64,
        max_cycles=5,
        per_agent_reward=per_agent,
    )


def test_world_state_after_a_compiled_step_reads_and_writes_the_kernel_arrays():
    """After a numba step the state tensors are made on first read, around the kernel's own
    arrays: what a caller reads or writes through them is what the next step uses."""
    core = BatchedFlock(1, 9, seed=0)
    core.reset()
    core.step(torch.zeros(1, 9, 2))
    world = core.world
    arrays = world.arrays()
    names = ("pos", "theta", "v", "omega", "robot_contact", "wall_contact")
    tensors = [getattr(world, name) for name in names]
    for tensor, array in zip(tensors, arrays, strict=True):
        assert np.shares_memory(tensor.numpy(), array)
    poses = torch.zeros(1, 9, 3)
    poses[..., 0] = torch.arange(9.0)
    world.set_poses(poses)
    np.testing.assert_array_equal(world.arrays()[0][0, :, 0], np.arange(9.0))
    with pytest.raises(AttributeError, match="no attribute 'velocity'"):
        world.velocity  # noqa: B018
