"""`flockzoo bench` and `flockzoo evaluate` score a policy at a pinned torch thread count (the
trainer's 1 by default), whatever the caller's count, and give the caller its count back: a
learned policy's chaotic episodes depend on it, so a checkpoint must score the same wherever
it is scored."""

from __future__ import annotations

import pytest
import torch

from flockzoo import cli
from flockzoo._threads import SCORING_THREADS, torch_threads
from flockzoo.specs import BenchSpec, EvalSpec


@pytest.fixture
def caller_threads():
    """The caller runs at 3 threads (restored after the test)."""
    before = torch.get_num_threads()
    torch.set_num_threads(3)
    yield 3
    torch.set_num_threads(before)


def test_the_block_runs_at_the_count_and_the_count_comes_back_after_an_error(caller_threads):
    with pytest.raises(RuntimeError, match="inside"), torch_threads(1):
        assert torch.get_num_threads() == 1
        raise RuntimeError("inside")
    assert torch.get_num_threads() == caller_threads


@pytest.mark.parametrize("spec", [BenchSpec, EvalSpec])
@pytest.mark.parametrize("bad", [0, -2, 1.5, True])
def test_a_bad_thread_count_is_refused_naming_the_field(spec, bad):
    with pytest.raises(ValueError, match=r"threads must be an int >= 1"):
        spec(policy="boids", threads=bad)


def threads_seen(monkeypatch, module, name: str) -> list[int]:
    """The torch thread count at each call of `module.name` (which still runs)."""
    seen: list[int] = []
    real = getattr(module, name)

    def recording(*args, **kwargs):
        seen.append(torch.get_num_threads())
        return real(*args, **kwargs)

    monkeypatch.setattr(module, name, recording)
    return seen


def test_bench_scores_at_the_pinned_count(tmp_path, monkeypatch, caller_threads):
    import flockzoo.bench.report as report

    seen = threads_seen(monkeypatch, report, "run_task")
    args = ["bench", "--policy", "field", "--tasks", "open", "--episodes", "1", "--seeds", "0",
            "--no-progress", "--no-plots"]  # fmt: skip
    assert cli.main([*args, "--out", str(tmp_path / "a")]) == 0
    assert cli.main([*args, "--out", str(tmp_path / "b"), "--threads", "2"]) == 0
    assert seen == [SCORING_THREADS, 2]
    assert torch.get_num_threads() == caller_threads
    # results stored at another count are not reused at the default one
    assert cli.main([*args, "--out", str(tmp_path / "b")]) == 2


def test_evaluate_scores_at_the_pinned_count(monkeypatch, caller_threads, capsys):
    import flockzoo.evaluation.runners as runners

    seen = threads_seen(monkeypatch, runners, "evaluate")
    args = ["evaluate", "--policy", "field", "--agents", "4", "--episodes", "1",
            "--max-cycles", "5"]  # fmt: skip
    assert cli.main(args) == 0
    assert seen == [SCORING_THREADS]
    assert torch.get_num_threads() == caller_threads
