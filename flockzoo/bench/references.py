"""The reference scores shipped with the package (`flockzoo/bench/references.json`).

`benchmarks/bench_references.py` makes the file (its command line is stored in it): random,
zero, boids, tuned boids, lookahead boids (its default, and its weight and lookahead distance
chosen per task on training maps), the field follower, each on every task's held-out maps,
and, on the tasks searched so far, `boids_searched`: boids with its five gains searched on the
task's training maps (`benchmarks/gain_search.py`); the bound scores 1 by definition and is
not run. A task's headroom is 1 minus the best
scripted reference's mean score.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources
from typing import Any

from flockzoo.bench.tasks import NO_LEARNING_HEADROOM

REFERENCES_FILE = "references.json"
"""The data file of the reference scores, in this package."""


@cache
def load_references() -> dict[str, Any]:
    """The parsed references.json (empty mapping when the package ships none)."""
    path = resources.files("flockzoo.bench").joinpath(REFERENCES_FILE)
    if not path.is_file():
        return {}
    return dict(json.loads(path.read_text()))


def reference_rows(task: str) -> dict[str, dict[str, float]]:
    """label -> summary (score, score_low, score_high, success, ...) of each reference on
    `task` (none if the file has no row for it)."""
    out = {}
    for label, ref in load_references().get("references", {}).items():
        row = ref.get("tasks", {}).get(task)
        if row is not None:
            out[label] = {k: v for k, v in row.items() if k != "scores"}
    return out


def reference_scores(task: str) -> dict[str, list[float]]:
    """label -> the per-episode scores of each reference on `task`."""
    out = {}
    for label, ref in load_references().get("references", {}).items():
        row = ref.get("tasks", {}).get(task)
        if row is not None:
            out[label] = list(row["scores"])
    return out


def headroom(task: str) -> float:
    """1 - the best scripted reference's mean score on `task` (NaN without references)."""
    rows = reference_rows(task)
    best = max((r["score"] for r in rows.values()), default=math.nan)
    return 1.0 - best


def needs_learning(task: str) -> bool | None:
    """Whether the task's headroom is at least NO_LEARNING_HEADROOM (None: not measured)."""
    room = headroom(task)
    return None if math.isnan(room) else room >= NO_LEARNING_HEADROOM
