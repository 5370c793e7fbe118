"""Export of the shared actor to one robot: round trips, loading without the training stack,
and clear errors for bad files."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential

from flockzoo.export import FORMATS, ExportError, export_actor, load_exported
from flockzoo.models import ACTION_KEY, PaperActor, SharedActorNet, make_shared_actor

D = 40
SUFFIX = {"torchscript": ".pt", "torch.export": ".pt2", "onnx": ".onnx"}
ONNX_DEPS = ("onnx", "onnxscript", "onnxruntime")


@pytest.fixture(scope="module")
def actor() -> TensorDictModule:
    torch.manual_seed(0)
    return make_shared_actor(D, 9, hidden=(32, 32))


@pytest.fixture(scope="module", params=FORMATS)
def exported(request, actor, tmp_path_factory):
    fmt = request.param
    if fmt == "onnx":  # optional format: its round trip runs where the [onnx] extra is installed
        for module in ONNX_DEPS:
            pytest.importorskip(module)
    path = tmp_path_factory.mktemp(fmt.replace(".", "_")) / f"nested/actor{SUFFIX[fmt]}"
    return fmt, export_actor(actor, path, obs_dim=D, format=fmt)


def test_round_trip_matches_pytorch(actor, exported):
    fmt, path = exported
    loaded = load_exported(path)
    assert loaded.format == fmt and loaded.obs_dim == D
    obs = torch.randn(64, D)
    with torch.no_grad():
        expected = actor.module(obs)
    torch.testing.assert_close(loaded(obs), expected, rtol=0, atol=1e-6)
    # One robot's observation, as a numpy scan: (D,) -> (2,).
    single = loaded(obs[3].numpy().astype(np.float64))
    assert single.shape == (2,) and single.dtype == torch.float32
    torch.testing.assert_close(single, expected[3], rtol=0, atol=1e-6)
    assert loaded(obs[:1]).shape == (1, 2)
    assert loaded(obs.reshape(4, 16, D)).shape == (4, 16, 2)
    with pytest.raises(ValueError, match=rf"\(\.\.\., {D}\)"):
        loaded(torch.zeros(3, D - 1))


def test_default_format_is_torch_export_loadable_by_torch_alone(actor, tmp_path):
    """The default file is a torch.export archive: torch.export.load and nothing else."""
    path = export_actor(actor, tmp_path / "actor.pt2", obs_dim=D)
    assert load_exported(path).format == "torch.export"
    module = torch.export.load(str(path)).module()
    obs = torch.randn(5, D)
    torch.testing.assert_close(module(obs), actor.module(obs).detach(), rtol=0, atol=1e-6)


def test_torchscript_file_is_plain_torch(actor, tmp_path):
    """A robot can load the TorchScript file with torch.jit.load and nothing else."""
    path = export_actor(actor, tmp_path / "actor.pt", obs_dim=D, format="torchscript")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        module = torch.jit.load(str(path))
    obs = torch.randn(5, D)
    torch.testing.assert_close(module(obs), actor.module(obs).detach(), rtol=0, atol=1e-6)
    with pytest.raises(Exception, match=f"obs_dim={D}"):  # the shape check is scripted too
        module(torch.zeros(D + 1))

    # load_exported in a fresh interpreter pulls in neither the models, the trainer nor
    # TorchRL/tensordict: the robot-side install is torch + this one module.
    code = textwrap.dedent(
        f"""
        import sys
        import torch
        from flockzoo.export import load_exported
        out = load_exported({str(path)!r})(torch.zeros({D}))
        assert out.shape == (2,), out.shape
        heavy = [m for m in sys.modules
                 if m.split(".")[0] in ("torchrl", "tensordict")
                 or m.startswith(("flockzoo.models", "flockzoo.training"))]
        assert not heavy, heavy
        """
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_export_accepts_bare_net_and_wrapped_actor(actor, tmp_path):
    obs = torch.randn(7, D)
    expected = actor.module(obs).detach()
    noise = TensorDictModule(lambda a: a + 1.0, in_keys=[ACTION_KEY], out_keys=[ACTION_KEY])
    for i, source in enumerate((actor.module, TensorDictSequential(actor, noise))):
        loaded = load_exported(export_actor(source, tmp_path / f"a{i}.pt", obs_dim=D))
        torch.testing.assert_close(loaded(obs), expected, rtol=0, atol=1e-6)


def test_export_leaves_the_trained_actor_alone(tmp_path):
    net = SharedActorNet(D, hidden=(8,)).train()
    export_actor(net, tmp_path / "a.pt", obs_dim=D)
    assert net.training
    assert all(p.requires_grad for p in net.parameters())
    assert not list(tmp_path.glob(".*tmp"))  # no temporary file left behind


def test_export_rejects_wrong_inputs(actor, tmp_path):
    with pytest.raises(ValueError, match="obs_dim=39 but the actor was built for obs_dim=40"):
        export_actor(actor, tmp_path / "a.pt", obs_dim=39)
    with pytest.raises(ValueError, match="unknown export format 'tflite'"):
        export_actor(actor, tmp_path / "a.tflite", obs_dim=D, format="tflite")
    with pytest.raises(ValueError, match=r"a\.pt: an ONNX export must end in \.onnx"):
        export_actor(actor, tmp_path / "a.pt", obs_dim=D, format="onnx")
    with pytest.raises(TypeError, match="centralized"):
        export_actor(PaperActor(9), tmp_path / "a.pt", obs_dim=D)
    with pytest.raises(TypeError, match="found 0"):
        export_actor(torch.nn.Linear(D, 2), tmp_path / "a.pt", obs_dim=D)
    with pytest.raises(IsADirectoryError):
        export_actor(actor, tmp_path, obs_dim=D)


def test_bad_files_raise_clear_errors(exported, tmp_path):
    _, good = exported
    with pytest.raises(FileNotFoundError, match="no exported actor"):
        load_exported(tmp_path / "missing.pt")
    with pytest.raises(IsADirectoryError):
        load_exported(tmp_path)

    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a model" * 10)
    with pytest.raises(ExportError, match="not an exported flockzoo actor"):
        load_exported(garbage)

    truncated = tmp_path / f"truncated{good.suffix}"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ExportError, match="corrupt, truncated"):
        load_exported(truncated)

    foreign = tmp_path / "foreign.pt"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.save(torch.jit.script(torch.nn.Linear(D, 2)), str(foreign))
    with pytest.raises(ExportError, match="not a flockzoo actor export"):
        load_exported(foreign)
    assert issubclass(ExportError, ValueError)


@pytest.mark.parametrize("missing", ["onnx", "onnxscript"])
def test_onnx_export_without_its_packages_says_how_to_install(
    actor, tmp_path, monkeypatch, missing
):
    monkeypatch.setitem(sys.modules, missing, None)  # what an uninstalled package looks like
    with pytest.raises(ImportError, match=rf"needs (\w+, )?{missing}\b.*(flockzoo|\.)\[onnx\]"):
        export_actor(actor, tmp_path / "a.onnx", obs_dim=D, format="onnx")
    assert not list(tmp_path.iterdir())  # nothing written


def test_onnx_load_without_onnxruntime_says_how_to_install(tmp_path, monkeypatch):
    path = tmp_path / "a.onnx"
    path.write_bytes(b"not read: the runtime check comes first")
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    with pytest.raises(ImportError, match=r"needs onnxruntime.*(flockzoo|\.)\[onnx\]"):
        load_exported(path)


def test_onnx_file_runs_in_onnxruntime_with_its_metadata(actor, tmp_path):
    for module in ONNX_DEPS:
        pytest.importorskip(module)
    import onnxruntime

    path = export_actor(actor, tmp_path / "actor.onnx", obs_dim=D, format="onnx")
    session = onnxruntime.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    meta = json.loads(session.get_modelmeta().custom_metadata_map["flockzoo_actor.json"])
    assert meta["format"] == "onnx" and meta["obs_dim"] == D
    obs = torch.randn(11, D)
    (out,) = session.run(None, {session.get_inputs()[0].name: obs.numpy()})
    torch.testing.assert_close(torch.from_numpy(out), actor.module(obs).detach(), atol=1e-5, rtol=0)


class _Marker:
    """Unpickling this writes a file: the stand-in for an attacker's code."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def _rewritten(good, out, edit):
    """A copy of the `.pt2` archive `good` at `out`, with `edit(member, data) -> data`
    applied to every member (named below the archive's root folder)."""
    import zipfile

    with zipfile.ZipFile(good) as src, zipfile.ZipFile(out, "w") as dst:
        for info in src.infolist():
            member = info.filename.split("/", 1)[1]
            dst.writestr(info.filename, edit(member, src.read(info.filename)))
    return out


@pytest.mark.parametrize("attack", ["weight", "constant", "sample_inputs", "extra_member"])
def test_crafted_torch_export_archive_is_refused_before_torch_unpickles_anything(
    actor, tmp_path, attack
):
    import io

    good = export_actor(actor, tmp_path / "good.pt2", obs_dim=D)
    marker = tmp_path / "ran"
    evil = io.BytesIO()
    torch.save(_Marker(str(marker)), evil)

    def edit(member, data):
        if attack == "weight" and member.endswith("weights_config.json"):
            config = json.loads(data)
            first = next(iter(config["config"].values()))
            first["use_pickle"] = True
            return json.dumps(config).encode()
        if attack == "weight" and member == "data/weights/weight_0":
            return evil.getvalue()
        if attack == "constant" and member.endswith("constants_config.json"):
            entry = {"path_name": "tensor_0", "is_param": False, "use_pickle": True}
            return json.dumps({"config": {"c": entry}}).encode()
        if attack == "sample_inputs" and member.startswith("data/sample_inputs/"):
            return evil.getvalue()  # torch retries a weights-only failure with a full unpickle
        return data

    crafted = _rewritten(good, tmp_path / "crafted.pt2", edit)
    if attack in ("constant", "extra_member"):
        import zipfile

        root = zipfile.ZipFile(good).namelist()[0].split("/", 1)[0]
        with zipfile.ZipFile(crafted, "a") as archive:
            name = "data/constants/tensor_0" if attack == "constant" else "data/aotinductor/x.so"
            archive.writestr(f"{root}/{name}", evil.getvalue())
    with pytest.raises(ExportError, match=r"crafted\.pt2: .*refused unread"):
        load_exported(crafted)
    assert not marker.exists()
    load_exported(good)  # the untouched export still loads


def test_exported_file_that_is_a_fifo_a_device_or_a_zip_bomb_is_refused(actor, tmp_path):
    import os
    import zipfile

    import flockzoo.export as export

    fifo = tmp_path / "actor.pt2"
    os.mkfifo(fifo)
    with pytest.raises(ExportError, match="not a regular file"):
        load_exported(fifo)  # without the check, open() blocks forever
    link = tmp_path / "zero.pt2"
    link.symlink_to("/dev/zero")
    with pytest.raises(ExportError, match="not a regular file"):
        load_exported(link)
    bomb = tmp_path / "bomb.pt2"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("a/extra/flockzoo_actor.json", "{}")
        archive.writestr("a/data/weights/weight_0", b"\0" * (export.MAX_EXPORT_BYTES + 1))
    assert bomb.stat().st_size < 2**20
    with pytest.raises(ExportError, match=r"bomb\.pt2: .*MAX_EXPORT_BYTES"):
        load_exported(bomb)
