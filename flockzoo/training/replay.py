"""The trainer's replay buffer: TorchRL's uniform replay, sampled without its per-call cost.

The trainer's replay was `ReplayBuffer(LazyTensorStorage(capacity), RandomSampler(),
batch_size)`. Its `sample()` indexes the stored TensorDict (`TensorDictBase.__getitem__`
over every key) behind the sampler, writer and transform layers, once per update: work the
same draw on plain tensors does not do, and a visible share of an update's own time
(docs/performance.md).

[`TransitionReplay`][flockzoo.training.replay.TransitionReplay] keeps the same ring (rows
written in order, the oldest overwritten once full) and draws the same indices the same way
(`torch.randint(0, len, (batch_size,))` from the global generator, as `RandomSampler` does),
then indexes each stored tensor once. tests/training/test_replay.py checks that its samples
equal TorchRL's, draw for draw, through a wrap-around.
"""

from __future__ import annotations

import torch

from flockzoo._extras import missing_train_extra

try:
    from tensordict import TensorDict, TensorDictBase
except ImportError as error:  # the 'train' extra
    raise missing_train_extra("flockzoo.training (flockzoo train)", error) from error

Key = str | tuple[str, ...]


class TransitionReplay:
    """Uniform replay over the last `capacity` transitions (flat TensorDicts of one batch
    dimension, all with the same keys and shapes), `batch_size` a sample.

    Raises:
        ValueError: `capacity` or `batch_size` is not positive; `sample` before any
            `extend`; `extend` with keys or shapes other than the first batch's.
    """

    def __init__(self, capacity: int, batch_size: int, device: torch.device | str = "cpu") -> None:
        if capacity < 1 or batch_size < 1:
            raise ValueError(
                f"TransitionReplay: capacity and batch_size must be >= 1, got {capacity} "
                f"and {batch_size}"
            )
        self.capacity, self.batch_size = capacity, batch_size
        self.device = torch.device(device)
        self._keys: list[Key] = []
        self._columns: list[torch.Tensor] = []
        self._cursor = 0
        self._len = 0

    def __len__(self) -> int:
        """Transitions held (at most `capacity`)."""
        return self._len

    def extend(self, data: TensorDictBase) -> None:
        """Append the rows of `data` (batch size (N,)), overwriting the oldest when full."""
        if data.batch_dims != 1:
            raise ValueError(
                f"TransitionReplay.extend takes transitions of one batch dimension, got batch "
                f"size {tuple(data.batch_size)}"
            )
        rows = data.batch_size[0]
        if rows == 0:
            return
        # leaves only (include_nested, leaves_only): every value is a tensor
        values: dict[Key, torch.Tensor] = dict(data.items(True, True))  # type: ignore[arg-type]
        if not self._columns:
            self._allocate(values)
        elif set(values) != set(self._keys):
            raise ValueError(
                f"TransitionReplay.extend: keys {sorted(map(str, values))} differ from the "
                f"buffer's {sorted(map(str, self._keys))}"
            )
        for key, column in zip(self._keys, self._columns, strict=True):  # before any write
            if values[key].shape[1:] != column.shape[1:]:
                raise ValueError(
                    f"TransitionReplay.extend: {key} has rows of shape "
                    f"{tuple(values[key].shape[1:])}, the buffer {tuple(column.shape[1:])}"
                )
        skip = max(rows - self.capacity, 0)  # a batch longer than the ring: its last rows
        index = (self._cursor + torch.arange(skip, rows, device=self.device)) % self.capacity
        for key, column in zip(self._keys, self._columns, strict=True):
            column[index] = values[key][skip:].to(self.device)
        self._cursor = (self._cursor + rows) % self.capacity
        self._len = min(self._len + rows, self.capacity)

    def sample(self) -> TensorDictBase:
        """`batch_size` transitions drawn uniformly with replacement."""
        if self._len == 0:
            raise ValueError("TransitionReplay.sample: the buffer is empty (extend it first)")
        index = torch.randint(0, self._len, (self.batch_size,), device=self.device)
        return TensorDict(
            {key: column[index] for key, column in zip(self._keys, self._columns, strict=True)},
            batch_size=(self.batch_size,),
            device=self.device,
        )

    def _allocate(self, values: dict[Key, torch.Tensor]) -> None:
        """One (capacity, ...) tensor per key, shaped and typed as the first batch's rows."""
        self._keys = list(values)
        self._columns = [
            torch.empty((self.capacity, *value.shape[1:]), dtype=value.dtype, device=self.device)
            for value in values.values()
        ]
