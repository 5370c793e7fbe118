"""Evaluation: single-policy episodes, multi-policy sweeps, tables, figures.

* [`evaluate`][flockzoo.evaluation.evaluate] (`flockzoo.evaluation.episodes`): one policy, one
  scenario and population size -> per-episode records
  ([`EvalResult`][flockzoo.evaluation.EvalResult]), on the batched core.
* [`sweep`][flockzoo.evaluation.sweep] ([`flockzoo.evaluation.sweep`][flockzoo.evaluation.sweep]):
  policies x scenarios x population sizes x seeds -> one tidy
  [`SweepTable`][flockzoo.evaluation.SweepTable] (`flockzoo.evaluation.table`) with means and 95%
  t-intervals over seeds (`flockzoo.evaluation.stats`), written as CSV and markdown.
* [`run_sweep`][flockzoo.evaluation.run_sweep] (`flockzoo.evaluation.report`): a sweep plus bar
  charts, trajectory images and GIFs in a folder (`flockzoo.evaluation.plots`); what
  `flockzoo sweep` runs.
* `SweepSpec(ray_address=...)`
  ([`flockzoo.evaluation.distributed`][flockzoo.evaluation.distributed]): the same sweep with its
  cells as Ray tasks, one per (scenario, n, seed), on a cluster; the same table.
* [`run_tuning`][flockzoo.evaluation.tuning.run_tuning]
  ([`flockzoo.evaluation.tuning`][flockzoo.evaluation.tuning]): the boids search per case and the
  held-out comparison, what `flockzoo tune` runs;
  [`run_evaluation`][flockzoo.evaluation.runners.run_evaluation] and
  [`run_render`][flockzoo.evaluation.runners.run_render]
  ([`flockzoo.evaluation.runners`][flockzoo.evaluation.runners]): `flockzoo evaluate` and
  `flockzoo render`.

Every `run_*` function takes its spec ([`flockzoo.specs`][flockzoo.specs]:
[`SweepSpec`][flockzoo.specs.SweepSpec], [`TuneSpec`][flockzoo.specs.TuneSpec],
[`EvalSpec`][flockzoo.specs.EvalSpec], [`RenderSpec`][flockzoo.specs.RenderSpec]), the same object
the command line builds.
* [`navigation_time_bound`][flockzoo.evaluation.navigation_time_bound]
  (`flockzoo.evaluation.bounds`): the time no policy can beat on a scenario.
"""

from __future__ import annotations

from flockzoo.evaluation.bounds import navigation_time_bound
from flockzoo.evaluation.episodes import (
    RECORD_KEYS,
    EvalResult,
    evaluate,
    evaluate_on,
    format_table,
)
from flockzoo.evaluation.report import SweepReport, run_sweep
from flockzoo.evaluation.runners import EvalReport, RenderReport, run_evaluation, run_render
from flockzoo.evaluation.stats import mean_ci95, t_critical
from flockzoo.evaluation.sweep import scenario_label, sweep
from flockzoo.evaluation.table import METRICS, UNITS, SweepTable
from flockzoo.evaluation.tuning import TuneReport, run_tuning
from flockzoo.policy import Policy, PolicyFactory
from flockzoo.specs import EvalSpec, RenderSpec, SweepSpec, TuneSpec

__all__ = [
    "METRICS",
    "RECORD_KEYS",
    "UNITS",
    "EvalReport",
    "EvalResult",
    "EvalSpec",
    "Policy",
    "PolicyFactory",
    "RenderReport",
    "RenderSpec",
    "SweepReport",
    "SweepSpec",
    "SweepTable",
    "TuneReport",
    "TuneSpec",
    "evaluate",
    "evaluate_on",
    "format_table",
    "mean_ci95",
    "navigation_time_bound",
    "run_evaluation",
    "run_render",
    "run_sweep",
    "run_tuning",
    "scenario_label",
    "sweep",
    "t_critical",
]
