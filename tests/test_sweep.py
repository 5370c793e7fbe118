"""The evaluation harness: a tiny sweep gives a well-formed table; writers round-trip; the
CI arithmetic; ``flockzoo sweep`` writes its folder."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import torch

from flockzoo import cli
from flockzoo.baselines import policy_factory
from flockzoo.evaluation import (
    METRICS,
    SweepSpec,
    SweepTable,
    evaluate,
    mean_ci95,
    run_sweep,
    scenario_label,
    sweep,
    t_critical,
)
from flockzoo.evaluation.table import columns

torch.set_num_threads(1)

TINY = {"policies": (), "seeds": (0, 1), "episodes": 1, "max_cycles": 30, "progress": False}


def tiny(**fields) -> SweepSpec:
    """A seconds-long sweep spec; its policies are passed to sweep() beside it."""
    return SweepSpec(**{**TINY, **fields})


def same(a: dict, b: dict) -> bool:
    """Row equality with NaN == NaN."""
    if a.keys() != b.keys():
        return False
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y:
            return False
    return True


@pytest.fixture(scope="module")
def table() -> SweepTable:
    start = time.perf_counter()
    out = sweep(
        tiny(scenarios=("open", "corridor"), agents=(9,)),
        {"zero": "zero", "random": "random", "boids": policy_factory("boids")},
    )
    assert time.perf_counter() - start < 30, "a tiny sweep must take seconds"
    return out


def test_tiny_sweep_table_is_well_formed(table):
    assert len(table) == 3 * 2 * 1
    assert [(r["policy"], r["scenario"], r["n_agents"]) for r in table.rows] == [
        (p, s, 9) for p in ("zero", "random", "boids") for s in ("open", "corridor")
    ]
    assert table.columns == columns() and all(list(r) == table.columns for r in table.rows)
    for m in METRICS:
        assert f"{m}_ci95" in table.columns
    for row in table.rows:
        assert row["seeds"] == 2 and row["episodes"] == 2
        assert 0 <= row["success_rate"] <= 1
        for m in ("alignment", "polarization", "cohesion", "group_area", "min_distance"):
            assert math.isfinite(row[m]) and math.isfinite(row[f"{m}_ci95"]), m
            assert row[f"{m}_ci95"] >= 0
        assert row["min_distance"] >= 2 * 0.105 - 1e-4
    # 30 steps cannot reach a goal ~8 m away: navigation time is NaN, not 0
    assert all(math.isnan(r["navigation_time"]) for r in table.rows)
    assert len(table.seed_rows) == 6 * 2
    # the cell mean is the mean of its seeds
    cell = table.cell("boids", "open", 9)
    seeds = [r for r in table.seed_rows if (r["policy"], r["scenario"]) == ("boids", "open")]
    assert cell["alignment"] == pytest.approx(np.mean([r["alignment"] for r in seeds]))
    # boids keeps its heading along the path far better than wild motion
    assert cell["alignment"] > table.cell("zero", "open", 9)["alignment"] + 0.3


def test_sweep_is_deterministic_and_one_seed_has_nan_ci(table):
    again = sweep(tiny(policies=("boids",)))
    assert same(again.rows[0], table.cell("boids", "open", 9))
    one = sweep(tiny(seeds=(3,)), {"zero": "zero"})
    row = one.rows[0]
    assert row["seeds"] == 1 and math.isfinite(row["alignment"])
    assert all(math.isnan(row[f"{m}_ci95"]) for m in METRICS)


def test_csv_round_trip_is_exact(table, tmp_path):
    table.to_csv(tmp_path / "t.csv")
    table.seeds_to_csv(tmp_path / "s.csv")
    back = SweepTable.read_csv(tmp_path / "t.csv", tmp_path / "s.csv")
    assert back.columns == table.columns and len(back) == len(table)
    assert all(same(a, b) for a, b in zip(back.rows, table.rows, strict=True))
    assert all(same(a, b) for a, b in zip(back.seed_rows, table.seed_rows, strict=True))


def test_markdown_round_trip_to_its_precision(table, tmp_path):
    path = table.write_markdown(tmp_path / "t.md", title="tiny")
    text = path.read_text()
    assert text.startswith("## tiny") and "95% Student t-interval" in text
    back = SweepTable.read_markdown(path)
    assert back.columns == table.columns and len(back) == len(table)
    for a, b in zip(back.rows, table.rows, strict=True):
        for k in table.columns:
            if isinstance(b[k], float) and not math.isfinite(b[k]):
                assert math.isnan(a[k])
            elif isinstance(b[k], float):
                assert a[k] == pytest.approx(b[k], rel=1e-3, abs=1e-12), k
            else:
                assert a[k] == b[k]


def test_t_interval():
    assert t_critical(1) == pytest.approx(12.706, abs=1e-3)
    assert t_critical(30) == pytest.approx(2.0423, abs=1e-4)
    assert t_critical(10**6) == pytest.approx(1.95996, abs=1e-4)
    mean, half, m = mean_ci95([1.0, 2.0, 3.0, math.nan])
    assert (mean, m) == (2.0, 3) and half == pytest.approx(4.3027 / math.sqrt(3))
    assert math.isnan(mean_ci95([5.0])[1]) and math.isnan(mean_ci95([])[0])
    scipy_stats = pytest.importorskip("scipy.stats")
    for df in (2, 7, 31, 45, 200):
        assert t_critical(df) == pytest.approx(scipy_stats.t.ppf(0.975, df), abs=1e-4)


def test_sweep_rejects_bad_arguments():
    with pytest.raises(ValueError, match="unknown scripted policy"):
        sweep(tiny(), {"x": "nope"})
    with pytest.raises(TypeError, match="unknown flockzoo option"):
        sweep(tiny(env_options={"not_an_option": 1}), {"zero": "zero"})
    with pytest.raises(ValueError, match=r"SweepSpec\.seeds must be distinct"):
        tiny(seeds=(1, 1))
    with pytest.raises(ValueError, match="at least one policy"):
        sweep(tiny())
    with pytest.raises(ValueError, match=r"SweepSpec\.episodes must be an int >= 1"):
        tiny(episodes=0)
    with pytest.raises(ValueError, match="'vicsek' is not in policies"):
        tiny(policies=("boids",), policy_options={"vicsek": {"cohesion_weight": 1}})
    assert scenario_label("examples/rooms.geojson") == "rooms"


def test_evaluate_api_still_works():
    result = evaluate(lambda obs, state: obs[..., :2] * 0, 9, "open", episodes=2, max_cycles=10)
    assert len(result.records) == 2 and result.summary()["steps"] == 10


def test_run_sweep_writes_tables_plots_trajectories_and_gifs(tmp_path):
    spec = tiny(out=str(tmp_path / "sw"), policies=("path", "vicsek"), seeds=(0,), max_cycles=12,
                gif_every=6)  # fmt: skip
    report = run_sweep(spec)
    root = report.out
    for name in ("table.csv", "table.md", "seeds.csv", "sweep.json"):
        assert (root / name).is_file(), name
    assert {p.stem for p in (root / "plots").glob("*.png")} == set(METRICS)
    assert {p.name for p in (root / "trajectories").iterdir()} == {
        "path_open_n9.png",
        "vicsek_open_n9.png",
    }
    assert {p.name for p in (root / "gifs").iterdir()} == {"path.gif", "vicsek.gif"}
    assert all(p.is_file() for p in report.files)


def test_cli_sweep(tmp_path, capsys):
    out = tmp_path / "cli"
    argv = ["sweep", "--policies", "boids", "zero", "--scenarios", "open", "--agents", "9",
            "--seeds", "0", "1", "--episodes", "1", "--max-cycles", "15", "--out", str(out),
            "--no-plots", "--no-media", "--policy-option", "boids.cohesion_weight=0.8"]  # fmt: skip
    assert cli.main(argv) == 0
    assert "| boids | open | 9 |" in capsys.readouterr().out
    back = SweepTable.read_csv(out / "table.csv")
    assert [r["policy"] for r in back.rows] == ["boids", "zero"]
    assert '"cohesion_weight": 0.8' in (out / "sweep.json").read_text()
    assert cli.main([*argv[:-1], "vicsek.cohesion_weight=1"]) == 2
    assert "'vicsek' is not in policies" in capsys.readouterr().err
    assert cli.main(["evaluate", "--policy", "boids", "--episodes", "1", "--max-cycles", "5"]) == 0


def test_every_policy_option_of_a_policy_is_kept(tmp_path, capsys):
    """Repeated --policy-option flags for one policy: each field arrives (tyro merges the
    flags' dicts shallowly; a nested dict per flag used to keep only the last field)."""
    import json

    out = tmp_path / "opts"
    argv = ["sweep", "--policies", "boids", "--scenarios", "open", "--agents", "9",
            "--seeds", "0", "--episodes", "1", "--max-cycles", "5", "--out", str(out),
            "--no-plots", "--no-media", "--no-progress",
            "--policy-option", "boids.cohesion_weight=0.8",
            "--policy-option", "boids.separation_radius=0.5",
            "--policy-option", "boids.path_weight=0.7"]  # fmt: skip
    assert cli.main(argv) == 0
    spec = json.loads((out / "sweep.json").read_text())["spec"]
    assert spec["policy_options"] == {
        "boids": {"cohesion_weight": 0.8, "separation_radius": 0.5, "path_weight": 0.7}
    }
    nested = tiny(policies=("boids",), policy_options={"boids": {"cohesion_weight": 1.0}})
    assert nested.policy_options == {"boids": {"cohesion_weight": 1.0}}
    with pytest.raises(ValueError, match="neither POLICY"):
        tiny(policies=("boids",), policy_options={"cohesion_weight": 1.0})
