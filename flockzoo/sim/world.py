"""Batched world state: B independent worlds of n robots sharing one geometry.

The world is physics only (poses, speeds, contacts, LiDAR); it knows nothing of rewards or of
any RL API. State lives in torch tensors, batch first, on one device:

| tensor | shape | meaning |
|---|---|---|
| `pos` | (B, n, 2) | robot centres x, y [m] |
| `theta` | (B, n) | headings [rad], wrapped to [-pi, pi) |
| `v` | (B, n) | linear speed driven in the last step [m/s] |
| `omega` | (B, n) | angular speed driven in the last step [rad/s] |
| `robot_contact` | (B, n) bool | the robot touched another robot in the last step |
| `wall_contact` | (B, n) bool | the robot touched a wall or obstacle in the last step |

Backends: `"numba"` (compiled CPU kernels, the default on CPU) and `"torch"` (vectorized,
any device, the default on CUDA). The slow, obviously-correct step they are tested against is
an oracle in the tests (`tests/sim/dynamics_oracle.py`), not a backend.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from flockzoo.config import FlockConfig
from flockzoo.sim._copies import pack, unpack
from flockzoo.sim._parallel import note_torch_cpu_world
from flockzoo.sim.dynamics import DynamicsParams, step_torch
from flockzoo.sim.lidar import LidarSpec, cast_lidar, lidar_numba_unchecked

BACKENDS = ("auto", "numba", "torch")

_STATE = ("pos", "theta", "v", "omega", "robot_contact", "wall_contact")
"""The state tensors, in the order of [`World.arrays`][flockzoo.sim.world.World.arrays]."""


def resolve_backend(backend: str, device: torch.device) -> str:
    """Map `"auto"` to the fastest backend for `device`; reject unknown names."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown simulation backend {backend!r}; choose one of {BACKENDS}")
    if backend == "auto":
        return "numba" if device.type == "cpu" else "torch"
    if backend == "numba" and device.type != "cpu":
        raise ValueError(f"backend {backend!r} runs on the CPU only, not on {device}")
    return backend


class World:
    """Poses and physics of `num_worlds` worlds of `n_agents` robots (module docstring)."""

    _segments_np: np.ndarray | None
    """The walls as a numpy view of `segments` for the CPU kernels (None on other devices)."""

    def __init__(
        self,
        segments: np.ndarray,
        num_worlds: int,
        n_agents: int,
        config: FlockConfig,
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float32,
        backend: str = "auto",
    ) -> None:
        if num_worlds < 1:
            raise ValueError(f"num_worlds must be >= 1, got {num_worlds}")
        if n_agents < 1:
            raise ValueError(f"n_agents must be >= 1, got {n_agents}")
        self.device = torch.device(device)
        self.dtype = dtype
        self.backend = resolve_backend(backend, self.device)
        if self.backend == "torch" and self.device.type == "cpu":
            note_torch_cpu_world()  # forked children then run torch on one thread
        self.config = config
        self.params = DynamicsParams.from_config(config)
        self._params_values = tuple(float(x) for x in self.params)  # what the kernel takes
        self.lidar_spec = LidarSpec.from_config(config)
        self.num_worlds = num_worlds
        self.n_agents = n_agents
        self.set_segments(segments)
        shape = (num_worlds, n_agents)
        self.pos = torch.zeros((*shape, 2), dtype=dtype, device=self.device)
        self.theta = torch.zeros(shape, dtype=dtype, device=self.device)
        self.v = torch.zeros(shape, dtype=dtype, device=self.device)
        self.omega = torch.zeros(shape, dtype=dtype, device=self.device)
        self.robot_contact = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self.wall_contact = torch.zeros(shape, dtype=torch.bool, device=self.device)
        self.numpy_dtype = np.dtype(str(dtype).removeprefix("torch."))
        self._arrays: tuple[np.ndarray, ...] | None = None

    # copies and pickles: tensors go by value (sim/_copies.py); the numpy views of them are
    # dropped and rebuilt on the new tensors (a view copied beside its tensor would become a
    # separate array, and the compiled kernels would read stale poses)
    def __getattr__(self, name: str) -> torch.Tensor:
        # only reached when `name` is not in __dict__: after a numba step the state tensors
        # are made from the kernel's arrays on first read (the per-step path reads the arrays
        # and never needs them)
        if name in _STATE:
            arrays = self.__dict__.get("_arrays")
            if arrays is not None and "pos" not in self.__dict__:
                self.__dict__.update(zip(_STATE, map(torch.from_numpy, arrays), strict=True))
                return self.__dict__[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __getstate__(self) -> dict:
        self.pos  # noqa: B018 - make the state tensors if a numba step left them to be made
        state = pack(self.__dict__)
        state["_segments_np"] = None
        state["_arrays"] = None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(unpack(state))
        if self.device.type == "cpu":
            self._segments_np = self.segments.numpy()
        self._params_values = tuple(float(x) for x in self.params)

    def set_segments(self, segments: np.ndarray) -> None:
        """Replace the walls and obstacles: segments (S, 4) rows [x0, y0, x1, y1] [m], shared
        by every world (a new map). Poses are left as they are: place the robots next."""
        segments = np.array(segments, dtype=np.float64).reshape(-1, 4)
        self.segments = torch.as_tensor(segments, dtype=self.dtype, device=self.device)
        self._segments_np = self.segments.numpy() if self.device.type == "cpu" else None

    def set_poses(self, poses: torch.Tensor, worlds: torch.Tensor | None = None) -> None:
        """Place robots: poses (W, n, 3) [x, y, theta] for the worlds indexed by `worlds`.

        `worlds` is a (W,) index or bool mask tensor, or None for all worlds. Speeds and
        contact flags of those worlds are cleared.
        """
        poses = torch.as_tensor(poses, dtype=self.dtype, device=self.device)
        index = slice(None) if worlds is None else worlds
        self.pos[index] = poses[..., :2]
        self.theta[index] = poses[..., 2]
        self.v[index] = 0.0
        self.omega[index] = 0.0
        self.robot_contact[index] = False
        self.wall_contact[index] = False

    @property
    def poses(self) -> torch.Tensor:
        """(B, n, 3) tensor of x [m], y [m], theta [rad]."""
        return torch.cat((self.pos, self.theta.unsqueeze(-1)), dim=-1)

    def step(self, action: torch.Tensor, u: torch.Tensor) -> None:
        """Advance every world by one control period.

        action (B, n, 2) in [-1, 1] (body-frame desired velocity / v_max; clipped by the
        caller), u (B, n) uniform samples in [0, 1) that pick new headings after contacts.
        """
        if self.backend == "numba":
            dtype = self.dtype
            action = action.to(dtype).contiguous()
            self.step_arrays(action.numpy(), u.to(dtype).contiguous().numpy())
            return
        result = step_torch(self.pos, self.theta, action, u, self.segments, self.params)
        dtype = self.dtype
        self.pos, self.theta, self.v, self.omega = (
            x if x.dtype == dtype else x.to(dtype) for x in result[:4]
        )
        self.robot_contact = result.robot_contact
        self.wall_contact = result.wall_contact
        self._arrays = None

    def step_arrays(self, action: np.ndarray, u: np.ndarray) -> None:
        """[`step`][flockzoo.sim.world.World.step] on the numba backend for numpy inputs that
        are C-contiguous and of the world's dtype already: action (B, n, 2) clipped, u (B, n).

        The kernel's new arrays become the [`arrays`][flockzoo.sim.world.World.arrays] views
        as they are; the state tensors are wrapped around them when first read.
        """
        from flockzoo.sim._dynamics_kernels import step_numba_prepared

        pos, theta = self.arrays()[:2]
        segments, params, _ = self.kernel_inputs()
        self.adopt(step_numba_prepared(pos, theta, action, u, segments, params))

    def adopt(self, arrays: Sequence[np.ndarray]) -> None:
        """Make a compiled step's new state (pos, theta, v, omega, robot_contact,
        wall_contact arrays, numba backend) the world's state, as they are; the state tensors
        are wrapped around them when first read."""
        state = self.__dict__
        for name in _STATE:
            state.pop(name, None)
        self._arrays = tuple(arrays)

    def kernel_inputs(self) -> tuple[np.ndarray, tuple[float, ...], LidarSpec]:
        """What the compiled kernels read besides the state (numba backend): the segments
        (S, 4) array, the dynamics parameters as floats and the LiDAR spec."""
        assert self._segments_np is not None  # CPU backends: __init__/__setstate__ set it
        return self._segments_np, self._params_values, self.lidar_spec

    def lidar_array(self, out: np.ndarray | None = None) -> np.ndarray:
        """(B, n, beams) LiDAR ranges as a numpy array (numba backend), written into `out` (a
        C-contiguous array of that shape and the world's dtype) when given."""
        pos, theta = self.arrays()[:2]
        return lidar_numba_unchecked(pos, theta, self._segments_np, self.lidar_spec, out)

    def arrays(self) -> tuple[np.ndarray, ...]:
        """numpy views (CPU only) of pos, theta, v, omega, robot_contact, wall_contact.

        Cached until the next step; in-place writes (`set_poses`) keep the views valid.
        """
        if self._arrays is None:
            self._arrays = tuple(
                x.numpy()
                for x in (
                    self.pos,
                    self.theta,
                    self.v,
                    self.omega,
                    self.robot_contact,
                    self.wall_contact,
                )
            )
        return self._arrays

    def lidar(self) -> torch.Tensor:
        """(B, n, beams) ranges [m] in [range_min, range_max] from the current poses."""
        spec = self.lidar_spec
        if self.backend == "numba":
            # the world's arrays are already valid and contiguous: skip the public checks
            return torch.from_numpy(self.lidar_array())
        return cast_lidar(
            self.pos, self.theta, self.segments, **spec._asdict(), backend=self.backend
        )
