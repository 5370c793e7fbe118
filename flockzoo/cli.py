"""The `flockzoo` command line: argv -> a spec ([`flockzoo.specs`][flockzoo.specs], `TrainConfig`)
-> the library function that runs it. The flags are generated from the specs with tyro; this
module holds only the wiring: `--config FILE`, `--resume RUN_DIR`, the epoch printer of
`train`, one-line errors (`--traceback` shows the full one) and Ctrl-C."""

from __future__ import annotations

import ast
import functools
import gc
import inspect
import itertools
import json
import math
import sys
import textwrap
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Annotated, Any

import tyro

DESCRIPTION = """\
Multi-robot flocking: train, evaluate, render, sweep, tune and bench.

`flockzoo COMMAND --help` lists a command's flags. --traceback (anywhere on the command
line) shows the full traceback of an error; --version prints flockzoo's version."""

RESUME_FLAGS = ("epochs", "progress")
"""TrainConfig flags a resumed run accepts (the rest come from the run's config.json)."""


@dataclass(frozen=True)
class UpgradeRun:
    """Rewrite the pickled checkpoints and replay chunks of a run folder written by an older
    flockzoo in the current data-only format. This unpickles them, which can run code: only
    for runs you trust."""

    run: tyro.conf.Positional[str]
    """Run folder."""
    trust_pickle: bool = False
    """I trust these files (required)."""


@dataclass(frozen=True)
class Command:
    """One subcommand: its spec (whose docstring is the command's help) and the function
    that runs it."""

    spec: type
    run: Callable[[Any, dict[str, Any]], int]
    extras: tuple[tuple[str, str], ...] = ()
    """(name, help) of the wiring flags beside the spec's (all optional strings)."""


def main(argv: Sequence[str] | None = None) -> int:
    """Run a command. Errors flockzoo raises about its input print one line
    (`flockzoo: error: ...`) and return 2; `--traceback` (anywhere) shows the full one."""
    argv = list(sys.argv[1:] if argv is None else argv)
    traceback = "--traceback" in argv
    argv = [a for a in argv if a != "--traceback"]
    if argv[:1] in (["--version"], ["-V"]):
        from flockzoo import __version__

        print(f"flockzoo {__version__}")
        return 0
    try:
        return _dispatch(argv)
    except Exception as error:
        if traceback or not _is_input_error(error):
            raise
        message = " ".join(str(error).split()) or type(error).__name__
        print(f"flockzoo: error: {message} (--traceback shows where)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        if traceback:
            raise
        print("\nflockzoo: interrupted", file=sys.stderr)
        return 130


def console() -> int:
    """The `flockzoo` command (and `python -m flockzoo.cli`): [`main`][flockzoo.cli.main]
    on `sys.argv`, then the process's objects are left out of the garbage collector's passes
    at interpreter shutdown (`gc.freeze`).

    Why: shutdown runs several full collections over every tracked object. With torch,
    TensorDict and TorchRL loaded (hundreds of thousands of objects) they took longer than
    the whole rest of a short command's teardown (docs/performance.md). Exit handlers still
    run, threads are still joined and objects are still freed by reference counting; only
    cycles left at exit are not collected, which the operating system's release of the
    memory makes moot. `main` itself does not freeze: a caller in a longer-lived process
    (tests, notebooks) keeps its collector.
    """
    code = main()
    gc.freeze()
    return code


def _dispatch(argv: list[str]) -> int:
    commands = _commands()
    name = next((a for a in argv if not a.startswith("-")), None)
    defaults: dict[str, Any] = {}
    wiring: dict[str, Any] = {}
    if name in commands:
        command = commands[name]
        _check_flags(name, command, argv)
        for flag, _ in command.extras:
            wiring[flag] = _pop_flag(argv, "--" + flag.replace("_", "-"))
        if wiring.get("resume"):
            from flockzoo.training.checkpoint import load_run_config

            defaults[name] = load_run_config(Path(wiring["resume"]))
        elif wiring.get("config"):
            defaults[name] = _load_config(command.spec, wiring["config"])
        wiring["given"] = _given_fields(argv)
    functions = {key: _tyro_function(key, c, defaults.get(key)) for key, c in commands.items()}
    parsed = tyro.extras.subcommand_cli_from_dict(
        functions, prog="flockzoo", description=DESCRIPTION, args=argv
    )
    assert name is not None  # tyro exits on a missing or unknown command
    command = commands[name]
    built = parsed["spec"]
    spec = command.spec(**{f.name: getattr(built, f.name) for f in fields(command.spec)})
    return int(command.run(spec, wiring))


def command_flags(command: Command) -> set[str]:
    """The flags `command` takes: its spec's fields (dashed, or the name its `tyro.conf.arg`
    gives; booleans also as `--no-NAME`), its wiring flags and `--help`."""
    import typing

    flags = {"-h", "--help"} | {"--" + flag.replace("_", "-") for flag, _ in command.extras}
    hints = typing.get_type_hints(command.spec, include_extras=True)
    for f in fields(command.spec):
        hint, name = hints[f.name], f.name.replace("_", "-")
        positional = False
        if typing.get_origin(hint) is Annotated:
            for meta in typing.get_args(hint)[1:]:
                name = getattr(meta, "name", None) or name
                positional = positional or type(meta).__name__ == "_PositionalCall"
            hint = typing.get_args(hint)[0]
        if positional or "Positional" in repr(hints[f.name]):
            continue
        flags.add("--" + name)
        if hint is bool:
            flags.add("--no-" + name)
    return flags


def _check_flags(name: str, command: Command, argv: list[str]) -> None:
    """A mistyped flag is one line naming the nearest valid one (tyro would print a box)."""
    import difflib

    known = command_flags(command)
    for arg in argv:
        if arg == "--":
            return
        flag = arg.split("=", 1)[0]
        if flag.startswith("--") and flag not in known:
            near = difflib.get_close_matches(flag, sorted(known), n=1, cutoff=0.6)
            hint = f"did you mean {near[0]}?" if near else f"`flockzoo {name} --help` lists them"
            raise ValueError(f"flockzoo {name}: unknown flag {flag}; {hint}")


def _tyro_function(name: str, command: Command, default: Any) -> Callable[..., dict[str, Any]]:
    """A function whose one parameter is the spec (flags without a prefix), plus the wiring
    flags, for tyro; it returns what tyro parsed. tyro leaves errors raised while building
    the spec to the caller here (a class at the root would print them in a box)."""

    def command_function(**kwargs: Any) -> dict[str, Any]:
        return kwargs

    cli_type = _with_help(command.spec)
    spec_type = Annotated[cli_type, tyro.conf.arg(name="")]  # type: ignore[valid-type]
    if default is not None:
        default = cli_type(**{f.name: getattr(default, f.name) for f in fields(command.spec)})
    params = [
        inspect.Parameter(
            "spec",
            inspect.Parameter.KEYWORD_ONLY,
            annotation=spec_type,
            default=default if default is not None else _default(cli_type),
        )
    ]
    for flag, _ in command.extras:
        metavar = {"config": "FILE", "resume": "RUN_DIR"}.get(flag, "STR")
        annotation = Annotated[str | None, tyro.conf.arg(metavar=metavar, help_behavior_hint="")]
        params.append(
            inspect.Parameter(flag, inspect.Parameter.KEYWORD_ONLY, annotation=annotation,
                              default=None)
        )  # fmt: skip
    command_function.__signature__ = inspect.Signature(params)  # type: ignore[attr-defined]
    command_function.__annotations__ = {p.name: p.annotation for p in params}
    args = "".join(f"\n    {flag}: {text}" for flag, text in command.extras)
    command_function.__doc__ = _doc(command.spec) + (f"\n\nArgs:{args}" if args else "")
    command_function.__name__ = name.replace("-", "_")
    return command_function


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (the string literal under each field), each on one
    line; a field a base dataclass declares has the base's docstring unless `cls` (or a
    nearer base) declares it again with its own."""
    docs = {}
    for klass in reversed(cls.__mro__):
        if not is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body  # type: ignore[attr-defined]
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
            ):
                docs[node.target.id] = " ".join(str(nxt.value.value).split())
    return docs


@functools.cache
def _with_help(cls: type) -> type:
    """A subclass of the spec whose fields carry their docstrings as tyro help, each joined
    into one paragraph (tyro would keep the docstring's line breaks). What tyro builds is
    turned back into `cls` by `_dispatch`."""
    import typing
    from dataclasses import MISSING, field, make_dataclass

    hints = typing.get_type_hints(cls, include_extras=True)
    docs = field_docs(cls)
    spec_fields = []
    for f in fields(cls):
        default: Any = (
            field(default=f.default) if f.default is not MISSING
            else field(default_factory=f.default_factory) if f.default_factory is not MISSING
            else field()
        )  # fmt: skip
        doc = docs.get(f.name) or None
        arg = tyro.conf.arg(help=doc, metavar=_metavar(hints[f.name]),
                            help_behavior_hint=_default_hint(hints[f.name], doc))  # fmt: skip
        # a type built at run time for tyro: mypy reads Annotated[...] as a static type
        hint = Annotated[hints[f.name], arg]  # type: ignore[name-defined,valid-type]
        spec_fields.append((f.name, hint, default))
    sub = make_dataclass(cls.__name__, spec_fields, bases=(cls,), frozen=True)
    sub.__doc__ = _doc(cls)
    sub.__module__ = cls.__module__
    return sub


def _metavar(hint: Any) -> str | None:
    """A plain metavar for an optional field (`STR`, not tyro's `{None}|STR`): None is what
    the flag's absence means, which its help says."""
    import types
    import typing

    if typing.get_origin(hint) is Annotated:
        hint = typing.get_args(hint)[0]
    if typing.get_origin(hint) not in (typing.Union, types.UnionType):
        return None
    rest = [a for a in typing.get_args(hint) if a is not type(None)]
    if len(rest) != 1:
        return None
    (inner,) = rest
    if typing.get_origin(inner) is typing.Literal:
        return "{" + ",".join(str(v) for v in typing.get_args(inner)) + "}"
    names = {str: "STR", int: "INT", float: "FLOAT", bool: "BOOL", Path: "PATH"}
    return names.get(inner)


def _default_hint(hint: Any, doc: str | None) -> Callable[[str], str] | None:
    """One default per help line: none added where the field's own doc states it, `none`
    for an absent or empty value (tyro would print `None` or an empty `(default: )`); a
    repeatable KEY=VALUE flag keeps tyro's `(repeatable)`."""
    import typing

    if typing.get_origin(hint) is Annotated:
        hint = typing.get_args(hint)[0]
    if typing.get_origin(hint) is dict:
        return None
    states_it = doc is not None and "(default" in doc.lower()

    def behaviour(default: str) -> str:
        if states_it:
            return ""
        if default.strip() in ("", "None", "()"):
            return "(default: none)"
        return f"(default: {default})"

    return behaviour


def _default(cls: type) -> Any:
    """The spec's defaults, or none for a spec with required fields."""
    from dataclasses import MISSING

    if any(f.default is MISSING and f.default_factory is MISSING for f in fields(cls)):
        return inspect.Parameter.empty
    return cls()


def _doc(cls: type) -> str:
    return " ".join((cls.__doc__ or "").split())


def _pop_flag(argv: list[str], flag: str) -> str | None:
    """Remove `flag VALUE` / `flag=VALUE` from argv and return VALUE (the last one)."""
    value = None
    i = 0
    while i < len(argv):
        if argv[i] == flag and i + 1 < len(argv):
            value = argv[i + 1]
            del argv[i : i + 2]
        elif argv[i].startswith(flag + "="):
            value = argv[i].partition("=")[2]
            del argv[i]
        else:
            i += 1
    return value


def _given_fields(argv: list[str]) -> set[str]:
    """Field names of the flags on the command line (`--no-progress` -> progress)."""
    names = set()
    for token in argv:
        if token.startswith("--") and len(token) > 2:
            name = token[2:].partition("=")[0].replace("-", "_")
            names.add(name.removeprefix("no_"))
            names.add(name)
    return names


def _load_config(cls: type, path: str) -> Any:
    from flockzoo.specs import load_spec

    return load_spec(cls, path)


# --- the commands ---------------------------------------------------------------------------


def _train(config: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.training import train
    from flockzoo.training.checkpoint import latest_epoch, load_run_config
    from flockzoo.training.config import TrainConfig
    from flockzoo.training.loop import TrainingInterrupted

    names = {f.name for f in fields(TrainConfig)}
    given = wiring["given"] & names
    # "env_option" is the flag of env_options, "checkpoint" etc. are not TrainConfig fields
    if "env_option" in wiring["given"]:
        given.add("env_options")
    printer = EpochPrinter()
    run = wiring.get("resume")
    try:
        if run:
            other = sorted(given - set(RESUME_FLAGS))
            if other:
                flags = ", ".join("--" + k.replace("_", "-") for k in other)
                raise ValueError(
                    f"--resume continues {run} with its saved config.json; {flags} "
                    "cannot be changed (only --epochs N, to extend the run, and --[no-]progress)"
                )
            saved_epochs = load_run_config(Path(run)).epochs
            done = (latest_epoch(Path(run)) or -1) + 1
            target = config.epochs
            if done and done >= target and "epochs" not in given:
                with warnings.catch_warnings():  # train's "already finished" is said below
                    warnings.filterwarnings("ignore", message=".*already finished its")
                    train(load_run_config(Path(run)), resume=run)  # finishes its bookkeeping
                print(
                    f"{run} is complete: {done} of {saved_epochs} epochs trained. To "
                    f"train longer, extend it: flockzoo train --resume {run} --epochs N "
                    f"(N > {done})"
                )
                return 0
            if done and done >= target:
                raise ValueError(
                    f"--epochs {target}: {run} has already trained {done} epochs; "
                    f"give a larger N to extend it"
                )
            saved = load_run_config(Path(run))
            result = train(
                saved, resume=run, epochs=config.epochs if "epochs" in given else None,
                progress=config.progress if "progress" in given else None, on_epoch=printer,
            )  # fmt: skip
        else:
            result = train(config, on_epoch=printer)
    except TrainingInterrupted as stop:
        print(
            f"\nflockzoo: interrupted; {str(stop).split(': ', 1)[1]}. Continue with: "
            f"{stop.resume_command}",
            file=sys.stderr,
        )
        return 130
    best = result.run / "best.json"
    plots = "reward.png, q_value.png" + (", success.png" if best.is_file() else "")
    print(f"run folder: {result.run} (metrics.csv, {plots}, checkpoints/)")
    if best.is_file():
        epoch = json.loads(best.read_text())["epoch"]
        print(f"best evaluated epoch: {epoch} (checkpoints/best.pt, loaded by --checkpoint "
              f"{result.run}; {result.run}:last loads the latest epoch)")  # fmt: skip
    return 0


class EpochPrinter:
    """Prints one line per finished epoch (through tqdm, so a progress bar stays intact),
    with a header and a legend before the first."""

    HEADER = (
        f"{'epoch':>5} {'n':>4} {'reward':>8} {'q_value':>8} {'align':>6} {'polar':>6} "
        f"{'contacts':>8} {'train_success':>14} {'eval_success':>12} {'eval_t':>6} "
        f"{'eval_c':>6} {'wall_s':>7}"
    )
    LEGEND = (
        "reward: mean team reward per step; q_value: mean critic estimate (discounted return "
        "of the scaled reward, docs/training.md); contacts: robots in contact per robot-step; "
        "train_success: training episodes (with exploration noise) that reached the goal / "
        "episodes that ended this epoch; eval_success, eval_t (mean time to goal, s), eval_c "
        "(contact events per robot-minute): the policy without noise on held-out episodes "
        "after the epoch (as `flockzoo evaluate`), * marks a new best (checkpoints/best.pt)"
    )

    def __init__(self) -> None:
        self.lines = 0

    def __call__(self, row: dict[str, float]) -> None:
        from tqdm import tqdm

        if not self.lines:
            for line in textwrap.wrap(self.LEGEND, 96):
                tqdm.write(line)
            tqdm.write(self.HEADER)
        episodes = int(row["episodes"])
        success = (
            f"{row['train_success']:.2f} ({round(row['train_success'] * episodes)}/{episodes})"
            if episodes
            else "- (0/0)"
        )
        if math.isfinite(row.get("eval_success", math.nan)):
            best = row.get("best_epoch") == row["epoch"]
            eval_success = f"{row['eval_success']:.2f}{'*' if best else ' '}"
            time_to_goal = row["eval_time_to_goal"]
            eval_t = f"{time_to_goal:.1f}" if math.isfinite(time_to_goal) else "-"
            eval_c = f"{row['eval_contacts']:.2f}"
        else:
            eval_success, eval_t, eval_c = "- ", "-", "-"
        tqdm.write(
            f"{int(row['epoch']):>5} {int(row['agents']):>4} {row['reward']:>8.2f} "
            f"{row['q_value']:>8.3f} {row['alignment']:>6.3f} {row['polarization']:>6.3f} "
            f"{row['collisions']:>8.4f} {success:>14} {eval_success:>12} {eval_t:>6} "
            f"{eval_c:>6} {row['wall_time']:>7.1f}"
        )
        self.lines += 1


def _evaluate(spec: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.evaluation import run_evaluation

    print(run_evaluation(spec).summary())
    return 0


def _render(spec: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.evaluation import run_render

    print(run_render(spec).summary())
    return 0


def _sweep(spec: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.evaluation import run_sweep

    report = run_sweep(spec)
    print(report.table.to_markdown(legend=False))
    print(f"wrote {len(report.files)} files under {report.out} (table.csv, table.md, plots/, ...)")
    return 0


def _tune(spec: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.evaluation import run_tuning

    print(run_tuning(spec).summary())
    return 0


def _bench(spec: Any, wiring: dict[str, Any]) -> int:
    from flockzoo.bench import list_tasks, run_bench

    if spec.list:
        print(list_tasks())
        return 0
    print(run_bench(spec).summary())
    return 0


def _upgrade_run(spec: UpgradeRun, wiring: dict[str, Any]) -> int:
    from flockzoo.training.checkpoint import load_run_config, run_lock, upgrade_legacy_run

    if not spec.trust_pickle:
        raise ValueError(
            f"upgrade-run {spec.run} unpickles its files, which can run code: add "
            "--trust-pickle for a run you trust"
        )
    load_run_config(Path(spec.run))  # a clear error, and no lock file, for a wrong path
    with run_lock(Path(spec.run)):
        files = upgrade_legacy_run(Path(spec.run))
    print(f"converted {len(files)} files in {spec.run}")
    return 0


CONFIG_HELP = (
    "YAML or JSON file of this command's fields (a run's sweep.json / tune.json too); flags "
    "given beside it override it"
)
TRAIN_EXTRAS = (
    (
        "config",
        "YAML or JSON file of TrainConfig fields, e.g. a run's config.json; flags given beside "
        "it override it",
    ),
    (
        "resume",
        "continue the run in RUN_DIR with its saved config (after Ctrl-C or a crash); with "
        "--epochs N, extend it to N epochs in all",
    ),
)


def _commands() -> dict[str, Command]:
    from flockzoo.specs import BenchSpec, EvalSpec, RenderSpec, SweepSpec, TuneSpec
    from flockzoo.training.config import TrainConfig

    config = (("config", CONFIG_HELP),)
    return {
        "train": Command(TrainConfig, _train, TRAIN_EXTRAS),
        "evaluate": Command(EvalSpec, _evaluate, config),
        "render": Command(RenderSpec, _render, config),
        "sweep": Command(SweepSpec, _sweep, config),
        "tune": Command(TuneSpec, _tune, config),
        "bench": Command(BenchSpec, _bench, config),
        "upgrade-run": Command(UpgradeRun, _upgrade_run),
    }


def _is_input_error(error: BaseException) -> bool:
    """A CheckpointError, or a ValueError / TypeError / OSError / ImportError raised by
    flockzoo's own code (a bad argument, file or missing extra: the message names it), as
    opposed to a failure deep inside a dependency, which keeps its traceback."""
    from flockzoo.training.checkpoint import CheckpointError

    if isinstance(error, CheckpointError):
        return True
    if not isinstance(error, (ValueError, TypeError, OSError, ImportError)):
        return False
    tb = error.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    package = str(Path(__file__).resolve().parent)
    return tb is not None and str(Path(tb.tb_frame.f_code.co_filename).resolve()).startswith(
        package
    )


if __name__ == "__main__":
    sys.exit(console())
