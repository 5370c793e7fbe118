"""Evaluation: single-policy episodes, multi-policy sweeps, tables, figures.

* :func:`evaluate` (:mod:`.episodes`): one policy, one scenario and population size ->
  per-episode records (:class:`EvalResult`), on the batched core.
* :func:`sweep` (:mod:`.sweep`): policies x scenarios x population sizes x seeds -> one tidy
  :class:`SweepTable` (:mod:`.table`) with means and 95% t-intervals over seeds
  (:mod:`.stats`), written as CSV and markdown.
* :func:`run_sweep` (:mod:`.report`): a sweep plus bar charts, trajectory images and GIFs in a
  folder (:mod:`.plots`); what ``flockzoo sweep`` runs.
* ``SweepSpec(ray_address=...)`` (:mod:`.distributed`): the same sweep with its cells as Ray
  tasks, one per (scenario, n, seed), on a cluster; the same table.
* :func:`run_tuning` (:mod:`.tuning`): the boids search per case and the held-out comparison,
  what ``flockzoo tune`` runs; :func:`run_evaluation` and :func:`run_render` (:mod:`.runners`):
  ``flockzoo evaluate`` and ``flockzoo render``.

Every ``run_*`` function takes its spec (:mod:`flockzoo.specs`: :class:`SweepSpec`,
:class:`TuneSpec`, :class:`EvalSpec`, :class:`RenderSpec`), the same object the command line
builds.
* :func:`navigation_time_bound` (:mod:`.bounds`): the time no policy can beat on a scenario.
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
