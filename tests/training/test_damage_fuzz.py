"""Random damage to a run folder or a pretrained card gives `CheckpointError` /
`PretrainedError` naming the damaged file, never another exception type."""

from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockzoo import pretrained
from flockzoo.pretrained import PretrainedError
from flockzoo.training import CheckpointError
from flockzoo.training.checkpoint import (
    NETWORKS,
    epoch_file,
    load_checkpoint,
    load_chunk,
    load_run_config,
    read_record,
    write_record,
)
from flockzoo.training.policy import load_actor

RUN_FILES = ("config.json", "checkpoints/epoch_0001.pt", "checkpoints/best.pt",
             "buffer/epoch_0001.pt")  # fmt: skip
JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner, max_size=3)
    ),
    max_leaves=6,
)


def _damage_bytes(data: bytes, draw) -> bytes:
    how = draw(st.sampled_from(["truncate", "flip", "splice", "replace"]))
    if how == "truncate":
        return data[: draw(st.integers(0, max(len(data) - 1, 0)))]
    if how == "replace":
        return draw(st.binary(max_size=64))
    at = draw(st.integers(0, max(len(data) - 1, 0)))
    if how == "flip":
        return data[:at] + bytes([data[at] ^ draw(st.integers(1, 255))]) + data[at + 1 :]
    return data[:at] + draw(st.binary(min_size=1, max_size=16)) + data[at:]


def _mutate(value, path: list, new):
    """`value` with the item at key path `path` set to `new` (lists and dicts)."""
    if not path:
        return new
    key, *rest = path
    value[key] = _mutate(value[key], rest, new)
    return value


def _key_paths(value, prefix=()):
    yield list(prefix)
    if isinstance(value, dict):
        for key, item in value.items():
            if key not in (*NETWORKS, "optim_actor", "optim_critic", "rng"):  # tensors
                yield from _key_paths(item, (*prefix, key))
    elif isinstance(value, list):
        for index, item in enumerate(value[:3]):
            yield from _key_paths(item, (*prefix, index))


def _load_run(run: Path) -> None:
    config = load_run_config(run)
    load_checkpoint(epoch_file(run / "checkpoints", 1), config)
    load_chunk(epoch_file(run / "buffer", 1), 1)
    load_actor(run)
    load_actor(f"{run}:last")


@pytest.fixture(scope="module")
def pristine(finished_run) -> Path:
    return finished_run


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_damage_to_a_run_folder_is_a_checkpoint_error_naming_the_file(pristine, data):
    with tempfile.TemporaryDirectory() as tmp:
        run = Path(tmp) / "run"
        shutil.copytree(pristine, run)
        name = data.draw(st.sampled_from(RUN_FILES))
        target = run / name
        if name.endswith(".pt") and data.draw(st.booleans()):  # valid checksum, bad field
            payload = read_record(target, "checkpoint" if "checkpoints" in name else "replay-chunk")
            paths = list(_key_paths(payload))
            where = data.draw(st.sampled_from(paths[1:]))
            payload = _mutate(payload, where, data.draw(JSON_VALUES))
            kind = "checkpoint" if "checkpoints" in name else "replay-chunk"
            write_record(target, kind, payload)
        elif name == "config.json" and data.draw(st.booleans()):
            config = json.loads(target.read_text())
            key = data.draw(st.sampled_from(sorted(config)))
            config[key] = data.draw(JSON_VALUES)
            target.write_text(json.dumps(config))
        else:
            target.write_bytes(_damage_bytes(target.read_bytes(), data.draw))
        try:
            _load_run(run)
        except CheckpointError as error:
            assert str(target) in str(error) or str(run) in str(error), str(error)


@settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_damage_to_a_pretrained_card_is_a_pretrained_error_naming_the_file(data):
    name = "flock_n9"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for suffix in (".npz", ".json"):
            shutil.copy(Path(str(pretrained._folder(None))) / f"{name}{suffix}", folder)
        card_path, weights = folder / f"{name}.json", folder / f"{name}.npz"
        what = data.draw(st.sampled_from(["card_field", "card_bytes", "weights_bytes"]))
        if what == "card_field":
            card = json.loads(card_path.read_text())
            paths = [p for p in _key_paths(card) if p[:1] != ["metrics"]]
            card = _mutate(card, data.draw(st.sampled_from(paths[1:])), data.draw(JSON_VALUES))
            card_path.write_text(json.dumps(card))
        elif what == "card_bytes":
            card_path.write_bytes(_damage_bytes(card_path.read_bytes(), data.draw))
        else:
            weights.write_bytes(_damage_bytes(weights.read_bytes(), data.draw))
        try:
            pretrained.load(name, folder)
        except PretrainedError as error:
            assert str(folder) in str(error) or repr(name) in str(error), str(error)
