"""benchmarks/bench_references.py: the headroom names each task's best reference, and a boids
gain search joins the shipped references as `boids_searched` without rerunning the others."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from flockzoo.bench.references import REFERENCES_FILE
from flockzoo.config import FlockConfig
from tests.helpers import BENCHMARKS, load_benchmark

pytest.importorskip("tensordict", reason="the train extra (gain_search's law)")

SHIPPED = BENCHMARKS.parent / "flockzoo" / "bench" / REFERENCES_FILE


@pytest.fixture
def br(monkeypatch):
    return load_benchmark("bench_references", monkeypatch)


@pytest.fixture
def gs(monkeypatch):
    return load_benchmark("gain_search", monkeypatch)


def write_search(gs, folder, task: str, law: str = "constant", bias: float = 0.5) -> None:
    """A gain_search.py result file for `task`: the constant law with every gain's bias at
    `bias` (the gains moved off boids' defaults)."""
    net = gs.make_net(FlockConfig())
    theta = np.zeros(sum(p.numel() for p in net.mlp.parameters()))
    theta[-5:] = bias
    folder.mkdir(exist_ok=True)
    data = {"command": "python benchmarks/gain_search.py (test)", "theta": theta.tolist(),
            "args": {"law": law, "task": task}}  # fmt: skip
    (folder / f"{task}_constant.json").write_text(json.dumps(data))


def test_the_headroom_is_left_by_each_tasks_best_reference(br):
    refs = {"a": {"tasks": {"x": {"score": 0.9}, "y": {"score": 0.5}}},
            "b": {"tasks": {"x": {"score": 0.8}}}}  # fmt: skip
    room = br.headrooms(refs)
    assert room["x"]["best"] == "a" and room["x"]["headroom"] == pytest.approx(0.1)
    assert room["x"]["needs_learning"] and room["y"]["best_score"] == 0.5


def test_add_searched_scores_boids_at_the_searched_gains_and_updates_the_headroom(br, gs, tmp_path):
    out = tmp_path / "references.json"
    shutil.copy(SHIPPED, out)
    before = json.loads(out.read_text())
    before["references"].pop(br.SEARCHED, None)
    out.write_text(json.dumps(before))
    write_search(gs, tmp_path / "searches", "open")
    args = ["--add-searched", "--tasks", "open", "bends", "--searched",
            str(tmp_path / "searches"), "--out", str(out)]  # fmt: skip
    assert br.main(args) == 0
    after = json.loads(out.read_text())
    entry = after["references"][br.SEARCHED]
    assert list(entry["tasks"]) == ["open"]  # bends has no search in the folder
    row = entry["tasks"]["open"]
    assert len(row["scores"]) == before["episodes"] * len(before["seeds"])  # the file's episodes
    params = entry["params"]["open"]["params"]
    assert params["separation_weight"] == pytest.approx(2.0 ** np.tanh(0.5), rel=1e-5)
    assert entry["command"].endswith(" ".join(args))
    for label, ref in before["references"].items():  # the others are not rerun
        assert after["references"][label] == ref
    best = max(r["tasks"]["open"]["score"] for r in after["references"].values())
    assert after["headroom"]["open"]["best_score"] == best
    table = br.markdown(after)
    assert "| boids_searched | " in table and "| (defaults) | 1.00 | 0.30 |" in table
    assert "| `open` | 1.38 | 0.41 |" in table  # every gain at 2 ** tanh(0.5) of its default


def test_a_search_of_another_law_or_task_is_refused_by_name(br, gs, tmp_path):
    write_search(gs, tmp_path, "open", law="linear")
    with pytest.raises(SystemExit, match="a linear law searched on 'open'"):
        br.searched("open", tmp_path)
    assert br.searched("bends", tmp_path) is None
