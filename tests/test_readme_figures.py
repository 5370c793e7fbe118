"""benchmarks/readme_figures.py: how it reads and rewrites the README's marked figures, on
sample texts (the measurements themselves take minutes and are not run here)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def figures():
    spec = importlib.util.spec_from_file_location(
        "readme_figures", REPO / "benchmarks" / "readme_figures.py"
    )
    module = importlib.util.module_from_spec(spec)
    sys.modules["readme_figures"] = module  # dataclasses look their module up by name
    try:
        spec.loader.exec_module(module)
        yield module
    finally:
        del sys.modules["readme_figures"]


SAMPLE = """# x

Training (<!-- figures:quickstart -->56 s of training on the 2-core machine with other
jobs beside it; the flock reaches the goal in 8 of 8 held-out episodes, 43.6 s, 4.2 contact
events per robot-minute, against 39.4 s for tuned boids, 41.5 s for the field follower and a
physical bound of 35.9 s<!-- /figures -->: a smoke test).

```bash
pip install torch==2.13.0 && pip install -e ".[train,dev]" && flockzoo train --agents 9 --out runs/q
```

That is the quick suite (<!-- figures:suite -->1,359 tests): 2 min 39 s on the 2-core
machine with other jobs beside it<!-- /figures -->. More text that isn't touched.
"""


def test_the_slots_are_read_across_line_breaks(figures):
    found = figures.read_figures(SAMPLE)
    assert found["quickstart"]["time"] == "43.6"
    assert found["quickstart"]["bound"] == "35.9"
    assert found["suite"] == {
        "tests": "1,359",
        "duration": "2 min 39 s",
        "machine": "2-core\nmachine with other jobs beside it",
    }


def test_rewriting_changes_the_measured_slots_only_and_keeps_the_wording(figures):
    new, changes = figures.rewrite(
        SAMPLE, {"quickstart": {"time": "44.1", "contacts": "4.2"}, "suite": {"tests": "1,402"}}
    )
    assert [(c.region, c.slot, c.old, c.new) for c in changes] == [
        ("quickstart", "time", "43.6", "44.1"),
        ("suite", "tests", "1,359", "1,402"),
    ]  # contacts measured unchanged: no change
    assert new == SAMPLE.replace("43.6 s", "44.1 s").replace("1,359", "1,402")
    assert figures.read_figures(new)["quickstart"]["time"] == "44.1"
    again, none = figures.rewrite(new, {"quickstart": {"time": "44.1"}})
    assert again == new and none == []


def test_a_value_that_differs_only_by_a_line_break_is_current(figures):
    new, changes = figures.rewrite(
        SAMPLE, {"suite": {"machine": "2-core machine with other jobs beside it"}}
    )
    assert new == SAMPLE and changes == []


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (SAMPLE.replace("held-out episodes", "episodes"), "no longer follows its template"),
        (SAMPLE.replace("<!-- figures:suite -->", ""), "no region"),
        (SAMPLE.replace("figures:suite", "figures:other"), "has no template"),
        (
            SAMPLE + "<!-- figures:suite -->1 tests): 2 s on the x<!-- /figures -->",
            "more than once",
        ),
    ],
)
def test_a_readme_that_drifted_from_the_templates_is_refused(figures, text, message):
    with pytest.raises(ValueError, match=message):
        figures.rewrite(text, {})


def test_a_slot_the_region_lacks_is_refused(figures):
    with pytest.raises(ValueError, match=r"has no slot \['speed'\]"):
        figures.rewrite(SAMPLE, {"suite": {"speed": "3"}})


@pytest.mark.parametrize(
    ("log", "tests", "duration"),
    [
        ("1359 passed, 12 skipped, 40 deselected in 159.31s (0:02:39)", "1,371", "2 min 39 s"),
        ("...\n===== 3 failed, 10 passed, 1 error, 2 xfailed in 48.4s =====\n", "16", "48 s"),
        ("5 passed in 1.0s\n7 passed, 1 warning in 61.6s (0:01:01)\n", "7", "1 min 2 s"),
    ],
)
def test_the_suite_figures_come_from_pytests_last_summary_line(figures, log, tests, duration):
    assert figures.suite_figures(log) == {"tests": tests, "duration": duration}


def test_a_log_without_a_summary_line_is_refused(figures):
    with pytest.raises(ValueError, match="no pytest summary line"):
        figures.suite_figures("collected 3 items\n")


def test_the_quickstart_command_is_the_readmes_train_command_without_the_installs(figures):
    words = figures.quickstart_command(SAMPLE)
    assert words == ["flockzoo", "train", "--agents", "9", "--out", "runs/q"]
    assert figures._with_out(words, Path("/tmp/r"))[-2:] == ["--out", "/tmp/r"]
    assert figures._with_out(words[:4], Path("/tmp/r"))[-2:] == ["--out", "/tmp/r"]


def test_check_reports_stale_figures_without_writing_and_the_rewrite_writes(
    figures, tmp_path, capsys
):
    readme = tmp_path / "README.md"
    readme.write_text(SAMPLE)
    log = tmp_path / "pytest.log"
    log.write_text("1400 passed, 2 skipped in 171.0s (0:02:51)\n")
    args = ["--readme", str(readme), "--skip", "quickstart", "--pytest-log", str(log)]
    assert figures.main([*args, "--check"]) == 1
    assert readme.read_text() == SAMPLE
    out = capsys.readouterr().out
    assert "suite.tests: '1,359' -> '1,402'" in out and "2 stale figure(s)" in out
    assert figures.main(args) == 0
    assert figures.read_figures(readme.read_text())["suite"]["tests"] == "1,402"
    assert figures.main([*args, "--check"]) == 0
    assert "README figures are current" in capsys.readouterr().out


def test_the_readme_follows_the_templates(figures):
    found = figures.read_figures((REPO / "README.md").read_text())
    assert set(found) == set(figures.REGIONS)
    assert figures.quickstart_command((REPO / "README.md").read_text())[:2] == ["flockzoo", "train"]
