"""Measure the figures the README quotes and rewrite them in place.

Usage::

    python benchmarks/readme_figures.py                   # measure all, rewrite README.md
    python benchmarks/readme_figures.py --check           # measure, report stale ones only
    python benchmarks/readme_figures.py --skip suite      # keep the suite's figures as they are
    python benchmarks/readme_figures.py --pytest-log LOG  # the suite's from a pytest output

The README marks each measured passage as a region, ``<!-- figures:NAME -->`` ...
``<!-- /figures -->``, whose text follows the template of ``REGIONS[NAME]``: literal words with
``{slot}`` places for the numbers. Rewriting replaces only the slots' text, so the README's
wording and line breaks stay as written; a region that no longer matches its template is an
error (edit the template and the README together). A region whose measurement is skipped
keeps its numbers.

What is measured:

* ``quickstart``: the ``flockzoo train`` command of the README's quick-start block, run as
  written except ``--out`` (a temporary folder); its training time is the run's last
  ``wall_time`` in ``metrics.csv``. The trained checkpoint, tuned boids and the field follower
  are then evaluated as ``flockzoo evaluate --agents 9 --episodes 8`` does (the same held-out
  spawn layouts for all three), with the physical time bound of those episodes.
* ``suite``: ``python -m pytest -q -m "not slow"`` (the README's suite command): the number of
  tests it ran (passed, failed, skipped, errors, xfail) and its wall time, from pytest's own
  summary line.

Both regions also name the machine they ran on: cores and the five-minute load average at the
end of the measurement, since a time on a shared machine means little without its load.
"""

from __future__ import annotations

import argparse
import csv
import os
import re
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
EPISODES = 8
"""Held-out episodes of the quick start's evaluations (the README's 'N of 8')."""


@dataclass(frozen=True)
class Region:
    """A marked passage of the README: its name and its template (`{slot}` for each number)."""

    name: str
    template: str

    @property
    def slots(self) -> list[str]:
        return re.findall(r"\{(\w+)\}", self.template)

    def pattern(self) -> re.Pattern[str]:
        """The template as a regular expression: literal words (any whitespace between them,
        so the README may wrap lines anywhere) and one lazy group per slot."""
        parts = re.split(r"(\{\w+\})", self.template)
        regex = []
        for part in parts:
            slot = re.fullmatch(r"\{(\w+)\}", part)
            if slot:
                regex.append(f"(?P<{slot.group(1)}>.+?)")
            else:
                regex.append(r"\s+".join(re.escape(word) for word in part.split(" ")))
        return re.compile(r"\A" + "".join(regex) + r"\Z", re.DOTALL)


REGIONS = {
    "quickstart": Region(
        "quickstart",
        "{train_s} s of training on the {machine}; the flock reaches the goal in {successes} of "
        "{episodes} held-out episodes, {time} s, {contacts} contact events per robot-minute, "
        "against {boids_time} s for tuned boids, {field_time} s for the field follower and a "
        "physical bound of {bound} s",
    ),
    "suite": Region("suite", "{tests} tests): {duration} on the {machine}"),
}
"""The README's measured passages by name."""

_MARKED = re.compile(r"<!-- figures:(\w+) -->(.*?)<!-- /figures -->", re.DOTALL)


@dataclass(frozen=True)
class Change:
    """One slot whose text the measurement changes."""

    region: str
    slot: str
    old: str
    new: str

    def __str__(self) -> str:
        return f"{self.region}.{self.slot}: {' '.join(self.old.split())!r} -> {self.new!r}"


def read_figures(text: str, regions: Mapping[str, Region] = REGIONS) -> dict[str, dict[str, str]]:
    """The current text of every slot of every marked region of `text`.

    Raises:
        ValueError: a marked region with no template, a template with no region, or a region
            whose text does not follow its template.
    """
    return {name: {k: v for k, (v, _) in slots.items()} for name, slots in _parse(text, regions)}


def _parse(
    text: str, regions: Mapping[str, Region]
) -> list[tuple[str, dict[str, tuple[str, tuple[int, int]]]]]:
    """Per region in file order: slot -> (its text, its span in `text`)."""
    found = []
    for marked in _MARKED.finditer(text):
        name = marked.group(1)
        if name not in regions:
            raise ValueError(f"README region {name!r} has no template; known: {sorted(regions)}")
        match = regions[name].pattern().match(marked.group(2))
        if match is None:
            raise ValueError(
                f"README region {name!r} no longer follows its template "
                f"{regions[name].template!r}: {marked.group(2)!r}"
            )
        base = marked.start(2)
        spans = {
            slot: (base + match.start(slot), base + match.end(slot)) for slot in match.re.groupindex
        }
        found.append((name, {slot: (match.group(slot), spans[slot]) for slot in spans}))
    names = [name for name, _ in found]
    if len(set(names)) != len(names):
        raise ValueError(f"README regions appear more than once: {names}")
    if missing := sorted(set(regions) - set(names)):
        raise ValueError(f"README has no region {missing} (<!-- figures:NAME --> markers)")
    return found


def rewrite(
    text: str, measured: Mapping[str, Mapping[str, str]], regions: Mapping[str, Region] = REGIONS
) -> tuple[str, list[Change]]:
    """`text` with each measured slot's text replaced, and the slots that changed.

    `measured` maps a region to the slots it measured; a region or slot left out keeps its
    text. A slot whose text differs only in whitespace (a line break) is unchanged.

    Raises:
        ValueError: as [`read_figures`][]; or a measured slot its region does not have.
    """
    edits: list[tuple[tuple[int, int], str]] = []
    changes: list[Change] = []
    for name, slots in _parse(text, regions):
        values = measured.get(name, {})
        if unknown := sorted(set(values) - set(slots)):
            raise ValueError(f"region {name!r} has no slot {unknown}; it has {sorted(slots)}")
        for slot, (old, span) in slots.items():
            new = values.get(slot)
            if new is not None and old.split() != new.split():
                edits.append((span, new))
                changes.append(Change(name, slot, old, new))
    for (start, end), new in sorted(edits, reverse=True):  # from the end: spans stay valid
        text = text[:start] + new + text[end:]
    return text, changes


# --- measuring --------------------------------------------------------------------------------


def machine() -> str:
    """This machine as the README names it: cores and the five-minute load average, taken as
    a measurement ends (both take minutes, so it spans most of the run; the one-minute
    figure tells only how the run ended)."""
    return f"{os.cpu_count()}-core machine at a 5-minute load average of {os.getloadavg()[1]:.1f}"


def quickstart_command(text: str) -> list[str]:
    """The first `flockzoo train ...` of the README's shell blocks, without the installs that
    precede it on its line."""
    for block in re.findall(r"```(?:bash|sh|shell)\n(.*?)```", text, re.DOTALL):
        for line in block.splitlines():
            for part in line.split("&&"):
                if part.split()[:2] == ["flockzoo", "train"]:
                    return shlex.split(part, comments=True)
    raise ValueError("README has no `flockzoo train` command in a bash block")


def _with_out(words: Sequence[str], out: Path) -> list[str]:
    """`words` with the value of `--out` replaced (appended if absent)."""
    words = list(words)
    if "--out" in words:
        words[words.index("--out") + 1] = str(out)
    else:
        words += ["--out", str(out)]
    return words


def measure_quickstart(text: str) -> dict[str, str]:
    """Run the README's training command into a temporary folder, then evaluate it, tuned
    boids and the field follower on the same held-out episodes (module docstring)."""
    from flockzoo.evaluation.runners import run_evaluation
    from flockzoo.specs import EvalSpec

    command = quickstart_command(text)
    with tempfile.TemporaryDirectory() as folder:
        run = Path(folder) / "quickstart"
        argv = [sys.executable, "-m", "flockzoo.cli", *_with_out(command[1:], run)]
        print("running:", shlex.join(command), f"(--out {run})", file=sys.stderr)
        subprocess.run(argv, check=True, cwd=REPO)
        with open(run / "metrics.csv", newline="") as handle:
            train_s = float(list(csv.DictReader(handle))[-1]["wall_time"])
        rows = {
            name: run_evaluation(EvalSpec(episodes=EPISODES, **source)).result.summary()
            for name, source in (
                ("trained", {"checkpoint": str(run)}),
                ("boids", {"policy": "tuned_boids", "agents": 9}),
                ("field", {"policy": "field", "agents": 9}),
            )
        }
    trained = rows["trained"]
    return {
        "train_s": f"{train_s:.0f}",
        "machine": machine(),
        "successes": f"{round(trained['success_rate'] * EPISODES)}",
        "episodes": f"{EPISODES}",
        "time": f"{trained['navigation_time']:.1f}",
        "contacts": f"{trained['contact_events_per_robot_minute']:.1f}",
        "boids_time": f"{rows['boids']['navigation_time']:.1f}",
        "field_time": f"{rows['field']['navigation_time']:.1f}",
        "bound": f"{trained['time_bound']:.1f}",
    }


_SUMMARY = re.compile(r"^=*\s*(?P<counts>\d+ \w+.*?) in (?P<seconds>[\d.]+)s\b", re.MULTILINE)
_COUNTED = ("passed", "failed", "skipped", "error", "errors", "xfailed", "xpassed")


def suite_figures(log: str) -> dict[str, str]:
    """Tests run and wall time from a pytest run's output (its last summary line, such as
    `1359 passed, 12 skipped in 159.31s (0:02:39)`); deselected tests are not counted.

    Raises:
        ValueError: no summary line in `log`.
    """
    summaries = list(_SUMMARY.finditer(log))
    if not summaries:
        raise ValueError("no pytest summary line ('N passed ... in S s') in the log")
    last = summaries[-1]
    tests = sum(
        int(count)
        for count, kind in re.findall(r"(\d+) (\w+)", last.group("counts"))
        if kind in _COUNTED
    )
    return {"tests": f"{tests:,}", "duration": duration(float(last.group("seconds")))}


def duration(seconds: float) -> str:
    """`159.3` -> `2 min 39 s`; under a minute `48 s`."""
    minutes, rest = divmod(round(seconds), 60)
    return f"{minutes} min {rest} s" if minutes else f"{rest} s"


def measure_suite() -> dict[str, str]:
    """Run the README's quick suite and read its figures from pytest's output."""
    argv = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "-p", "no:cacheprovider"]
    print("running:", shlex.join(argv[1:]), file=sys.stderr)
    start = time.perf_counter()
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True)
    print(f"pytest exited {done.returncode} after {time.perf_counter() - start:.0f} s",
          file=sys.stderr)  # fmt: skip
    return {**suite_figures(done.stdout), "machine": machine()}


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--readme", type=Path, default=README)
    parser.add_argument("--check", action="store_true",
                        help="report stale figures (exit 1 if any) without writing")  # fmt: skip
    parser.add_argument("--skip", nargs="*", choices=sorted(REGIONS), default=[],
                        help="regions not to measure (their figures are kept)")  # fmt: skip
    parser.add_argument("--pytest-log", type=Path,
                        help="the suite's figures from this pytest output, no new run")  # fmt: skip
    args = parser.parse_args(argv)
    text = args.readme.read_text()
    read_figures(text)  # refuse a README whose regions drifted before hours of measuring
    measured: dict[str, dict[str, str]] = {}
    if "quickstart" not in args.skip:
        measured["quickstart"] = measure_quickstart(text)
    if "suite" not in args.skip:
        if args.pytest_log is not None:
            measured["suite"] = suite_figures(args.pytest_log.read_text())  # its machine unknown
        else:
            measured["suite"] = measure_suite()
    new, changes = rewrite(text, measured)
    for change in changes:
        print(change)
    if args.check:
        print(f"{len(changes)} stale figure(s)" if changes else "README figures are current")
        return 1 if changes else 0
    if changes:
        args.readme.write_text(new)
        print(f"rewrote {len(changes)} figure(s) in {args.readme}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
