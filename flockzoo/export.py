"""Export the trained shared actor to a self-contained file one robot can run.

A real robot (the paper's TurtleBot 3) sees only its own LiDAR and odometry, so what it needs
is the decentralized [`SharedActorNet`][flockzoo.models.SharedActorNet]: observation (obs_dim,)
float32 -> action (2,) in [-1, 1]. [`export_actor`][flockzoo.export.export_actor] writes exactly
that network, without the TorchRL wrapper, exploration noise or optimizer state;
[`load_exported`][flockzoo.export.load_exported] runs it with torch alone (this module imports
neither flockzoo's models nor its training code, nor TorchRL).

Formats (`FORMATS`):

* `"torch.export"` (default): a `torch.export` `.pt2` archive
  (`torch.export.load(path).module()`), the format torch recommends going forward; needs
  nothing beyond torch. Its graph is traced for a batch (N, obs_dim) with dynamic N; the
  callable from [`load_exported`][flockzoo.export.load_exported] also accepts a single (obs_dim,)
  observation.
* `"torchscript"`: `torch.jit` archive (`.pt`), loadable by `torch.jit.load` in any
  Python torch, or LibTorch from C++ (e.g. a ROS node). Kept while torch ships `torch.jit`:
  torch >= 2.11 marks it deprecated; it still works, and this module silences only that
  warning.
* `"onnx"`: an ONNX model (`.onnx`, the suffix is required), written by `torch.onnx`'s
  `torch.export`-based exporter, for ONNX Runtime, TensorRT and the like. Optional: export
  needs the `onnx` and `onnxscript` packages, [`load_exported`][flockzoo.export.load_exported] needs
  `onnxruntime` (`pip install "flockzoo[onnx]"`); without them an `ImportError` says so.
  The batch dimension is dynamic, as for `"torch.export"`.

Every file carries the metadata `flockzoo_actor.json` (format, obs_dim, action_dim, hidden
widths, flockzoo version; `extra/flockzoo_actor.json` in the torch archives, a
`metadata_props` entry in ONNX), which [`load_exported`][flockzoo.export.load_exported] checks, so a
wrong or damaged file fails with [`ExportError`][flockzoo.export.ExportError] rather than with a
torch stack trace.

**Files are data.** An exported file may come from anyone, so loading it runs none of its code:
the file is read once (a regular file of at most
[`MAX_EXPORT_BYTES`][flockzoo.export.MAX_EXPORT_BYTES]) and, for a `torch.export` archive,
checked before torch sees it. `torch.export.load` unpickles (`weights_only=False`) every weight
or constant whose config says `use_pickle`, the legacy `data/weights/MODEL.pt` files and
custom objects, falls back to unpickling sample inputs that the weights-only loader refuses,
and loads compiled AOTInductor libraries; an actor export needs none of these, so an archive
holding any of them (or any member that is not a plain tensor, a JSON config or the graph, or
members declaring more than `MAX_EXPORT_BYTES` uncompressed) is refused with
[`ExportError`][flockzoo.export.ExportError].
"""

from __future__ import annotations

import contextlib
import copy
import importlib.util
import io
import json
import os
import re
import tempfile
import warnings
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

from flockzoo._extras import install_command
from flockzoo._files import FileRefused, read_bytes

if TYPE_CHECKING:
    from tensordict.nn import TensorDictModule

    from flockzoo.models import SharedActorNet

FORMATS = ("torch.export", "torchscript", "onnx")
DEFAULT_FORMAT = "torch.export"
METADATA_FILE = "flockzoo_actor.json"
MAX_EXPORT_BYTES = 256 * 2**20
"""Largest exported actor read, as a file and unpacked [bytes] (256 MiB; the paper's 256x256
actor is 0.3 MB)."""
_ARCHIVE_MEMBERS = re.compile(
    r"(archive_format|archive_version|byteorder|\.data/version|\.data/serialization_id"
    r"|models/[^/]+\.json|data/weights/weight_\d+|data/weights/[^/]+_weights_config\.json"
    r"|data/constants/tensor_\d+|data/constants/[^/]+_constants_config\.json"
    r"|data/sample_inputs/[^/]+\.pt|extra/[^/]+\.json)"
)
"""The members of a `torch.export` archive of an actor (below its root folder): plain tensor
payloads, JSON configs, the graph and the sample inputs; nothing that torch would unpickle as
code or load as a compiled library."""
EXPORT_VERSION = 1
_BATCH = {"obs": {0: torch.export.Dim("batch")}}
"""Dynamic batch dimension of the exported graph (SharedActorNet.forward's argument `obs`)."""


class ExportError(ValueError):
    """The file is not an actor written by [`export_actor`][flockzoo.export.export_actor] (wrong
    kind, corrupt, truncated)."""


@contextlib.contextmanager
def _quiet_jit() -> Iterator[None]:
    """Silence torch's `torch.jit ... is deprecated` warnings, and only those."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r"`torch\.jit\.", category=DeprecationWarning)
        yield


def _require(modules: tuple[str, ...], purpose: str) -> None:
    """`ImportError` with the install command when one of `modules` is not installed."""
    missing = []
    for name in modules:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):  # a None entry in sys.modules, a broken package
            found = False
        if not found:
            missing.append(name)
    if missing:
        raise ImportError(
            f"{purpose} needs {', '.join(missing)}: {install_command('onnx')} (or: pip install "
            "onnx onnxscript onnxruntime)"
        )


def _find_shared_net(actor: nn.Module) -> SharedActorNet:
    """The one [`SharedActorNet`][flockzoo.models.SharedActorNet] inside `actor` (itself, a
    TensorDictModule, a sequence)."""
    from flockzoo.models import PaperActor, ResidualBoidsNet, SharedActorNet

    nets = [m for m in actor.modules() if isinstance(m, SharedActorNet)]
    if len(nets) == 1:
        return nets[0]
    if any(isinstance(m, ResidualBoidsNet) for m in actor.modules()):
        raise TypeError(
            "the residual actor (boids plus a learned correction) is not exportable yet: its "
            "boids part is Python code, not a traced graph; run it with "
            "flockzoo.pretrained.load or the checkpoint instead"
        )
    if any(isinstance(m, PaperActor) for m in actor.modules()):
        raise TypeError(
            "the paper's CNN actor is centralized (it reads the global state grid) and cannot "
            "run on one robot; export the shared actor (make_shared_actor) instead"
        )
    raise TypeError(
        f"expected a SharedActorNet or a module holding exactly one, found {len(nets)} in "
        f"{type(actor).__name__}"
    )


def export_actor(
    actor_net: SharedActorNet | TensorDictModule,
    path: str | os.PathLike[str],
    obs_dim: int,
    format: str = DEFAULT_FORMAT,
) -> Path:
    """Write the shared actor to `path`; return the path written.

    The exported network maps one robot's observation (obs_dim,) float32 -> (2,), and a batch
    (N, obs_dim) -> (N, 2). The trained module is not modified (a CPU float32 copy in eval
    mode is exported). Missing parent directories are created; the file is written to a
    temporary name first and renamed, so an interrupted export never leaves a half file.

    Args:
        actor_net: the [`SharedActorNet`][flockzoo.models.SharedActorNet], or the TensorDictModule
            from [`make_shared_actor`][flockzoo.models.make_shared_actor] (possibly inside a
            sequence with an exploration module, which is left out).
        path: destination file (suggested suffix `.pt2` for torch.export, `.pt` for
            TorchScript; `.onnx` is required for ONNX).
        obs_dim: observation length the robot will feed; must match the network's, so the
            caller states what the deployment expects.
        format: `"torch.export"` (default), `"torchscript"` or `"onnx"`.

    Raises:
        ValueError: unknown `format`, `obs_dim` not the network's, an ONNX `path`
            without the `.onnx` suffix.
        ImportError: `format="onnx"` without the `onnx`/`onnxscript` packages.
    """
    if format not in FORMATS:
        raise ValueError(f"unknown export format {format!r}; choose one of {FORMATS}")
    path = Path(path)
    if format == "onnx":
        if path.suffix.lower() != ".onnx":
            raise ValueError(
                f"export path {path}: an ONNX export must end in .onnx (load_exported "
                "tells ONNX files from torch archives by it)"
            )
        _require(("onnx", "onnxscript"), "ONNX export (format='onnx')")
    shared = _find_shared_net(actor_net)
    if obs_dim != shared.obs_dim:
        raise ValueError(f"obs_dim={obs_dim} but the actor was built for obs_dim={shared.obs_dim}")
    net = copy.deepcopy(shared).to(device="cpu", dtype=torch.float32).eval()
    for p in net.parameters():
        p.requires_grad_(False)

    from flockzoo import __version__

    meta = json.dumps(
        {
            "flockzoo_export": EXPORT_VERSION,
            "format": format,
            "obs_dim": net.obs_dim,
            "action_dim": net.action_dim,
            "hidden": list(net.hidden),
            "flockzoo_version": __version__,
        }
    )
    if path.is_dir():
        raise IsADirectoryError(f"export path {path} is a directory; give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    # the temporary name keeps the suffix: torch.export.save warns about any other than .pt2
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(fd)
    try:
        if format == "torchscript":
            with _quiet_jit():
                scripted = torch.jit.script(net)
                torch.jit.save(scripted, tmp_name, _extra_files={METADATA_FILE: meta})
        elif format == "torch.export":
            program = torch.export.export(
                net, (torch.zeros(2, net.obs_dim),), dynamic_shapes=_BATCH
            )
            torch.export.save(program, tmp_name, extra_files={METADATA_FILE: meta})
        else:
            onnx_program = torch.onnx.export(
                net,
                (torch.zeros(2, net.obs_dim),),
                dynamo=True,
                dynamic_shapes=_BATCH,
                verbose=False,
            )
            if onnx_program is None:  # only the legacy exporter (dynamo=False) returns None
                raise RuntimeError("torch.onnx.export(dynamo=True) returned no ONNXProgram")
            onnx_program.model.metadata_props[METADATA_FILE] = meta
            onnx_program.save(tmp_name)
        os.replace(tmp_name, path)
    finally:
        if os.path.exists(tmp_name):
            os.remove(tmp_name)
    return path


class _OnnxModule:
    """An ONNX Runtime session as a tensor -> tensor callable (CPU)."""

    def __init__(self, session: Any) -> None:
        self.session = session
        self.input_name: str = session.get_inputs()[0].name

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        (out,) = self.session.run(None, {self.input_name: x.contiguous().numpy()})
        return torch.from_numpy(out)


class ExportedActor:
    """A loaded actor: `actor(obs)` with obs (obs_dim,) or (..., obs_dim) -> (..., 2).

    Accepts tensors or array-likes (e.g. a numpy LiDAR scan), runs in inference mode on CPU
    and returns a float32 tensor. `module` is the raw torch.export graph module,
    TorchScript module or (ONNX) a wrapper of the ONNX Runtime session, `metadata` the
    JSON written at export.
    """

    def __init__(self, module: Any, metadata: dict[str, Any]) -> None:
        self.module = module
        self.metadata = metadata
        self.format: str = metadata["format"]
        self.obs_dim: int = int(metadata["obs_dim"])
        self.action_dim: int = int(metadata["action_dim"])

    def __call__(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(obs, dtype=torch.float32, device="cpu")
        if x.dim() == 0 or x.shape[-1] != self.obs_dim:
            raise ValueError(
                f"observation must have shape (..., {self.obs_dim}), got {tuple(x.shape)}"
            )
        lead = x.shape[:-1]
        with torch.inference_mode(), _quiet_jit():
            out = self.module(x.reshape(-1, self.obs_dim))
        return out.reshape(*lead, self.action_dim)

    def __repr__(self) -> str:
        return f"ExportedActor(format={self.format!r}, obs_dim={self.obs_dim})"


def _read_metadata(path: Path, data: bytes) -> dict[str, Any]:
    """The JSON [`export_actor`][flockzoo.export.export_actor] stored in the archive `data`
    (read from `path`); [`ExportError`][flockzoo.export.ExportError] if absent."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            unpacked = sum(info.file_size for info in archive.infolist())
            if unpacked > MAX_EXPORT_BYTES:
                raise ExportError(
                    f"{path}: its members declare {unpacked} bytes unpacked, more than the "
                    f"{MAX_EXPORT_BYTES} (MAX_EXPORT_BYTES) an actor export may hold; refused"
                )
            names = [n for n in archive.namelist() if n.endswith(f"extra/{METADATA_FILE}")]
            if not names:
                raise ExportError(
                    f"{path} is a torch archive but not a flockzoo actor export "
                    f"(no {METADATA_FILE}); write it with flockzoo.export.export_actor"
                )
            meta = json.loads(archive.read(names[0]))
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as err:
        raise ExportError(
            f"{path} is not an exported flockzoo actor (not a readable TorchScript or "
            f"torch.export archive: corrupt, truncated or another kind of file): {err}"
        ) from err
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ExportError(f"{path}: damaged {METADATA_FILE}: {err}") from err
    return _check_metadata(path, meta)


def _check_torch_export_archive(path: Path, data: bytes) -> None:
    """Refuse (`ExportError`) a `torch.export` archive that would make `torch.export.load`
    unpickle or load code (the module docstring says which members do); nothing in it is
    unpickled here either (sample inputs are read weights-only)."""

    def refuse(why: str) -> ExportError:
        return ExportError(
            f"{path}: {why}; an exported flockzoo actor holds only tensors, JSON and its graph, "
            "so this file is refused unread (torch would unpickle it, which can run code)"
        )

    try:
        with zipfile.ZipFile(io.BytesIO(data)) as archive:
            names = archive.namelist()
            roots = {name.split("/", 1)[0] for name in names}
            if len(roots) != 1 or any("/" not in name for name in names):
                raise refuse(f"its members are not inside one root folder ({sorted(roots)[:3]})")
            for name in names:
                member = name.split("/", 1)[1]
                if member.endswith("/"):
                    continue  # a folder entry
                if not _ARCHIVE_MEMBERS.fullmatch(member):
                    raise refuse(f"unexpected archive member {member!r}")
                if member.endswith("_config.json") and member.startswith("data/"):
                    config = json.loads(archive.read(name))
                    entries = config.get("config") if isinstance(config, dict) else None
                    if not isinstance(entries, dict):
                        raise refuse(f"{member} is not a weights or constants config")
                    for key, entry in entries.items():
                        if not isinstance(entry, dict) or entry.get("use_pickle") is not False:
                            raise refuse(f"{member} marks {key!r} as a pickle (use_pickle)")
                        if not str(entry.get("path_name", "")).startswith(("weight_", "tensor_")):
                            raise refuse(f"{member}: {key!r} is not a plain tensor")
                elif member.startswith("data/sample_inputs/"):
                    try:  # torch would retry a refused file with weights_only=False
                        torch.load(io.BytesIO(archive.read(name)), weights_only=True)
                    except Exception:
                        raise refuse(f"{member} is not weights-only data") from None
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError) as err:
        raise ExportError(f"{path}: corrupt or truncated archive: {err}") from err
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as err:
        raise refuse(f"a damaged config ({err})") from err


def _check_metadata(path: Path, meta: Any) -> dict[str, Any]:
    """`meta` if it describes an export this flockzoo can load, else
    [`ExportError`][flockzoo.export.ExportError]."""
    if not isinstance(meta, dict) or meta.get("format") not in FORMATS:
        raise ExportError(f"{path}: {METADATA_FILE} names no known format: {meta!r}")
    if meta.get("flockzoo_export", 0) > EXPORT_VERSION:
        raise ExportError(
            f"{path} was written by a newer flockzoo (export version "
            f"{meta['flockzoo_export']} > {EXPORT_VERSION}); upgrade flockzoo"
        )
    return meta


def _load_onnx(path: Path, data: bytes) -> ExportedActor:
    """An `.onnx` export (the bytes `data` read from `path`) run by ONNX Runtime."""
    _require(("onnxruntime",), f"loading the ONNX actor {path}")
    import onnxruntime

    try:
        session = onnxruntime.InferenceSession(data, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own Fail/InvalidProtobuf classes
        raise ExportError(
            f"{path} is not an exported flockzoo actor (not a readable ONNX model: corrupt, "
            f"truncated or another kind of file): {err}"
        ) from err
    raw = session.get_modelmeta().custom_metadata_map.get(METADATA_FILE)
    if raw is None:
        raise ExportError(
            f"{path} is an ONNX model but not a flockzoo actor export (no {METADATA_FILE}); "
            "write it with flockzoo.export.export_actor"
        )
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as err:
        raise ExportError(f"{path}: damaged {METADATA_FILE}: {err}") from err
    meta = _check_metadata(path, meta)
    if meta["format"] != "onnx":
        raise ExportError(f"{path}: ONNX file whose {METADATA_FILE} says format {meta['format']!r}")
    return ExportedActor(_OnnxModule(session), meta)


def load_exported(path: str | os.PathLike[str]) -> ExportedActor:
    """Load a file written by [`export_actor`][flockzoo.export.export_actor] and return a callable
    actor.

    torch.export and TorchScript files need only torch; an `.onnx` file needs
    `onnxruntime` (`ImportError` with the install command otherwise). Raises
    `FileNotFoundError` for a missing file and [`ExportError`][flockzoo.export.ExportError] for a
    file that is not a (complete) flockzoo actor export.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no exported actor at {path}")
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a directory, not an exported actor file")
    try:
        data = read_bytes(path, MAX_EXPORT_BYTES, limit_name="MAX_EXPORT_BYTES")
    except FileRefused as err:
        raise ExportError(f"{err}; not an exported actor") from None
    if path.suffix.lower() == ".onnx":
        return _load_onnx(path, data)
    meta = _read_metadata(path, data)
    if meta["format"] == "onnx":
        raise ExportError(f"{path}: {METADATA_FILE} says ONNX, but the file is a torch archive")
    if meta["format"] == "torch.export":
        _check_torch_export_archive(path, data)
    try:
        if meta["format"] == "torchscript":
            with _quiet_jit():
                module = torch.jit.load(io.BytesIO(data), map_location="cpu")
        else:
            module = torch.export.load(io.BytesIO(data)).module()
    except Exception as err:  # torch raises RuntimeError/KeyError/... for damaged archives
        raise ExportError(f"{path}: could not load the {meta['format']} actor: {err}") from err
    return ExportedActor(module, meta)
