"""Training throughput: one DDPG update and one collector step, at n = 9 and n = 100.

    python benchmarks/bench_train.py [--agents 9 100] [--threads 1 2] [--hidden 256,256 128,128]
        [--critic team grid] [--updates-per-step 1 0.5]

Times (medians of 5 repeats of 10 updates) one full update of the trainer
(`Learner.update`: the critic's loss and step, the actor's loss and step, the Polyak target
update) on a fixed replay batch of 32, and one step of the trainer's collector (batched env +
actor + exploration noise). The paper's budget is 50,000 steps with one update each, so a
run costs about ``50,000 * (updates_per_step * update + step)``.

flockzoo's update, replay and collector against TorchRL's own (docs/training.md)::

    python benchmarks/bench_train.py --against-torchrl [--agents 9] [--critic centralized]

times, interleaved, the same update through `DDPGLoss.loss_value` / `loss_actor` and
`SoftUpdate` on the same networks and batch (the order of TorchRL's sota DDPG script), a
sample of 32 from `ReplayBuffer(LazyTensorStorage, RandomSampler)` against `TransitionReplay`,
and an env step of `Collector` against `InlineCollector`.

Whole process against a plain PyTorch loop (docs/performance.md)::

    python benchmarks/bench_train.py --whole [--epochs 3] [--steps-per-epoch 1000] [--repeats 3]

(``--marginal``: also one-epoch runs, for the ratio of what the epochs after the first cost;
``--together``: the two processes of a pair at the same time, one core each; ``--with-eval``:
``flockzoo train`` with its default per-epoch evaluation, the run as a user launches it)
times, as separate processes run alternately, (a) ``flockzoo train --agents 9 --epochs E
--steps-per-epoch S --eval-every 0`` (default recipe, no per-epoch evaluation: the reference
has none) and (b) the reference: a plain eager-PyTorch loop of the same algorithm
(``--algorithm``, default td3 as ``flockzoo train``'s; ddpg) in a fresh interpreter
(``--reference-loop``) that does the same work with the same networks and nothing else: it
imports torch and the simulator core (no TorchRL), steps one `BatchedFlock` world E x S
times with the shared actor plus Gaussian noise, keeps the transitions in preallocated
tensors, and after the same warm-up does the same number of updates (batch 32, the
centralized critic's TD(0) target with target networks, the critic's step, the actor's step
through the updated critic, the Polyak update; TD3's twin critic, target smoothing and delay
with td3). It reports
the median of each and the median of the pairs' ratios (a) / (b).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

import torch


def time_update(
    agents: int, hidden: tuple[int, ...], critic: str = "team", repeats: int = 5
) -> float:
    """Median seconds of one DDPG update."""
    _, _, learner, batch = _learner_and_batch(agents, hidden, critic)
    batch = batch[:32]

    def update() -> None:
        learner.update(batch)

    for _ in range(3):
        update()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(10):
            update()
        times.append((time.perf_counter() - start) / 10)
    return statistics.median(times)


def _learner_and_batch(agents: int, hidden: tuple[int, ...], critic: str):
    """A learner of the default recipe at `agents` robots with `critic`, and a replay batch
    of 32 from a rollout."""
    from flockzoo.training import TrainConfig, builders
    from flockzoo.training.update import Learner

    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(
        agents=agents, actor_hidden=hidden, critic=critic, env_options=options, algorithm="ddpg"
    )
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic_module = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    learner = Learner.build(config, actor, critic_module)
    learner.actor_warmup_updates = 0  # every timed update trains both networks
    with torch.no_grad():
        batch = env.rollout(40, actor, break_when_any_done=False)
    batch = builders.team_transitions(
        batch,
        config.reward_scale,
        config.reward_offset,
        config.critic,
        goal_value=config.derived.goal_value,
    )
    return config, env, learner, batch


def _interleaved(calls: dict, repeats: int = 7, inner: int = 10) -> dict[str, float]:
    """Median seconds of one call of each, the repeats of all interleaved (so a change of
    the machine's speed moves both alike), after 3 warm-up calls each."""
    for call in calls.values():
        for _ in range(3):
            call()
    times: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            for _ in range(inner):
                call()
            times[name].append((time.perf_counter() - start) / inner)
    return {name: statistics.median(t) for name, t in times.items()}


def against_torchrl(agents: int, hidden: tuple[int, ...], critic: str) -> None:
    """Print flockzoo's update, replay sample and collector step against TorchRL's own."""
    import warnings

    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, ReplayBuffer
    from torchrl.data.replay_buffers import RandomSampler
    from torchrl.objectives import DDPGLoss, SoftUpdate

    from flockzoo.models import ROBOT_VALUE_KEY
    from flockzoo.training import builders
    from flockzoo.training.collection import InlineCollector
    from flockzoo.training.replay import TransitionReplay

    config, env, learner, batch = _learner_and_batch(agents, hidden, critic)
    loss = DDPGLoss(learner.actor, learner.critic, delay_actor=True, delay_value=True)
    if critic != "team":
        loss.set_keys(
            state_action_value=ROBOT_VALUE_KEY,
            reward=("robot", "reward"),
            done=("robot", "done"),
            terminated=("robot", "terminated"),
        )
    loss.make_value_estimator(gamma=config.gamma)
    updater = SoftUpdate(loss, tau=config.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), foreach=True)
    optim_critic = torch.optim.Adam(loss.value_network_params.values(True, True), foreach=True)
    sample = batch[:32]

    def torchrl_update() -> None:  # sota-implementations/ddpg/ddpg.py's update()
        value_loss, _ = loss.loss_value(sample)
        value_loss.backward()
        optim_critic.step()
        optim_critic.zero_grad(set_to_none=True)
        actor_loss, _ = loss.loss_actor(sample)
        actor_loss.backward()
        optim_actor.step()
        optim_actor.zero_grad(set_to_none=True)
        updater.step()

    ours = TransitionReplay(10_000, 32)
    theirs = ReplayBuffer(storage=LazyTensorStorage(10_000), sampler=RandomSampler(), batch_size=32)
    for _ in range(20):
        ours.extend(batch)
        theirs.extend(batch)

    policy = builders.exploration_policy(learner.actor, builders.make_exploration(config, env))
    frames = config.derived.frames_per_batch
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        collectors = {
            "flockzoo": iter(InlineCollector(env, policy, frames)),
            "TorchRL": iter(
                Collector(
                    builders.make_env(config),  # an env of its own, the same seed
                    policy,
                    frames_per_batch=frames,
                    total_frames=-1,
                    auto_register_policy_transforms=False,
                )
            ),
        }
        update = _interleaved({"flockzoo": lambda: learner.update(sample),
                               "TorchRL": torchrl_update})  # fmt: skip
    replay = _interleaved({"flockzoo": ours.sample, "TorchRL": theirs.sample}, inner=100)
    batch_time = _interleaved(
        {name: (lambda it=it: next(it)) for name, it in collectors.items()}, repeats=5, inner=1
    )
    steps = config.update_every
    print(f"| n = {agents}, {critic} critic, hidden {hidden} | flockzoo [ms] | TorchRL [ms] "
          "| TorchRL / flockzoo |")  # fmt: skip
    print("|---|--:|--:|--:|")
    for what, times, per in (
        ("update (critic step, actor step, Polyak)", update, 1),
        ("replay sample of 32", replay, 1),
        ("collector, one env step", batch_time, steps),
    ):
        a, b = times["flockzoo"] / per * 1e3, times["TorchRL"] / per * 1e3
        print(f"| {what} | {a:.3f} | {b:.3f} | {b / a:.2f}x |")
    print(f"\nload average {os.getloadavg()[0]:.2f}, {torch.get_num_threads()} thread(s)")


def time_collector_step(agents: int, repeats: int = 5) -> float:
    """Median seconds of one collector step (one env step of one world)."""
    from flockzoo.training import TrainConfig, builders

    config = TrainConfig(agents=agents, algorithm="ddpg")
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    policy = builders.exploration_policy(actor, builders.make_exploration(config, env))
    collector = builders.make_collector(config, env, policy)
    batches = iter(collector)
    next(batches)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        next(batches)
        times.append((time.perf_counter() - start) / config.update_every)
    collector.shutdown()
    return statistics.median(times)


def reference_loop(agents: int, steps: int, threads: int, algorithm: str = "td3") -> None:
    """The plain eager-PyTorch run the whole-process comparison divides by (module
    docstring): the trainer's default recipe (the centralized critic over the state grid and
    each robot's observation, per-robot rewards, actor widths (256, 256), batch 32, warm-up
    100 steps, 50 steps then 50 updates, gamma 0.999, tau 0.005, Adam (actor 1e-4, critic 3e-4)
    with foreach=True, noise sigma 0.2) under `algorithm`, written out without TorchRL: DDPG's
    update, or TD3's (a second critic in the critics' one Adam, the smaller target critic's
    value of the target action plus noise 0.2 clipped at 0.5, the actor's step and the
    targets' on every second update). The networks are flockzoo's own modules (plain torch),
    so both sides compute the same thing."""
    import copy

    from flockzoo.batched import BatchedFlock
    from flockzoo.models.centralized_critic import CentralizedCritic
    from flockzoo.nets.actor import SharedActorNet

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    env = BatchedFlock(1, agents, "open", per_agent_reward=True, seed=0)
    obs_dim, hidden = env.obs_dim, (256, 256)
    actor = SharedActorNet(obs_dim, hidden)
    grid = env.state().shape[1:]
    critic = CentralizedCritic(agents, obs_dim, grid[-1], hidden)
    actor_target, critic_target = copy.deepcopy(actor), copy.deepcopy(critic)
    critics = [critic]
    if algorithm == "td3":
        critics.append(CentralizedCritic(agents, obs_dim, grid[-1], hidden))
    targets = [critic_target, *(copy.deepcopy(c) for c in critics[1:])]
    delay = 2 if algorithm == "td3" else 1
    # foreach=True as the trainer's optimizers (the same numbers, less optimizer time on the
    # CPU, where torch's default is the per-tensor loop): the same update, the faster way
    optim_actor = torch.optim.Adam(actor.parameters(), lr=1e-4, foreach=True)
    critic_params = [p for c in critics for p in c.parameters()]
    optim_critic = torch.optim.Adam(critic_params, lr=3e-4, foreach=True)
    gamma, tau, batch, warmup, every = 0.999, 0.005, 32, 100, 50
    o_buf = torch.empty((steps, agents, obs_dim))
    s_buf = torch.empty((steps, *grid))
    a_buf = torch.empty((steps, agents, 2))
    r_buf = torch.empty((steps, agents, 1))
    o2_buf = torch.empty((steps, agents, obs_dim))
    s2_buf = torch.empty((steps, *grid))
    d_buf = torch.empty((steps, 1, 1))
    pairs = list(zip(actor.parameters(), actor_target.parameters(), strict=True))
    for c, t in zip(critics, targets, strict=True):
        pairs += list(zip(c.parameters(), t.parameters(), strict=True))

    def update(k: int) -> None:
        idx = torch.randint(0, filled, (batch,))
        o, s, a, r = o_buf[idx], s_buf[idx], a_buf[idx], r_buf[idx]
        o2, s2, d = o2_buf[idx], s2_buf[idx], d_buf[idx]
        with torch.no_grad():
            a2 = actor_target(o2)
            if algorithm == "td3":
                a2 = (a2 + (0.2 * torch.randn_like(a2)).clamp(-0.5, 0.5)).clamp(-1.0, 1.0)
            q2 = torch.stack([t(s2, o2, a2) for t in targets]).amin(0)
            target = r + gamma * (1.0 - d) * q2
        loss_value = sum((c(s, o, a) - target).pow(2).mean() for c in critics)
        optim_critic.zero_grad()
        loss_value.backward()
        optim_critic.step()
        if k % delay:
            return
        for p in critic.parameters():  # the actor's loss through the updated critic
            p.requires_grad_(False)
        loss_actor = -critic(s, o, actor(o)).mean()
        for p in critic.parameters():
            p.requires_grad_(True)
        optim_actor.zero_grad()
        loss_actor.backward()
        optim_actor.step()
        with torch.no_grad():
            for p, t in pairs:
                t.lerp_(p, tau)

    obs, state = env.reset()[0], env.state()[0]
    filled = updates = 0
    for t in range(steps):
        with torch.no_grad():
            action = (actor(obs) + 0.2 * torch.randn(agents, 2)).clamp(-1.0, 1.0)
        out = env.step(action.unsqueeze(0))
        o_buf[t], s_buf[t], a_buf[t], r_buf[t, :, 0] = obs, state, action, out.reward[0]
        o2_buf[t], s2_buf[t] = out.obs[0], env.state()[0]
        d_buf[t] = float(out.terminated[0])
        done = bool(out.terminated[0] | out.truncated[0])
        obs = env.reset()[0] if done else out.obs[0]
        state = env.state()[0]
        filled = t + 1
        if filled % every == 0 and filled >= warmup:
            for _ in range(every):
                update(updates)
                updates += 1


def _run(cmd: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, children) of one process."""
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime + after.ru_stime - used.ru_utime - used.ru_stime


def _run_together(cmds: dict[str, list[str]]) -> dict[str, tuple[float, float]]:
    """Wall and CPU seconds of each process, all started at once (one core each)."""
    start = time.perf_counter()
    procs = {
        subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).pid: name
        for name, cmd in cmds.items()
    }
    result = {}
    while procs:
        pid, status, usage = os.wait4(-1, 0)
        name = procs.pop(pid)
        if os.waitstatus_to_exitcode(status) != 0:
            raise RuntimeError(f"{name} failed ({cmds[name]})")
        result[name] = (time.perf_counter() - start, usage.ru_utime + usage.ru_stime)
    return result


def _train_flags(
    epochs: int, steps_per_epoch: int, threads: int, evaluate: bool, algorithm: str
) -> list[str]:
    """`flockzoo train`'s flags of a timed run: the default recipe under `algorithm`, without
    its per-epoch evaluation unless `evaluate` (the user's default run)."""
    flags = ["--agents", "9", "--epochs", str(epochs), "--steps-per-epoch", str(steps_per_epoch)]
    flags += ["--algorithm", algorithm]
    if not evaluate:
        flags += ["--eval-every", "0"]
    return [*flags, "--threads", str(threads)]


def _pair(
    epochs: int,
    steps_per_epoch: int,
    threads: int,
    together: bool = False,
    evaluate: bool = False,
    algorithm: str = "td3",
) -> dict[str, tuple[float, float]]:
    """One `flockzoo train` run and one reference run of the same length, back to back (or,
    `together`, at the same time): {name: (wall, cpu)}."""
    run_dir = tempfile.mkdtemp(prefix="bench_train_")
    train_cmd = [
        sys.executable, "-m", "flockzoo.cli", "train",
        *_train_flags(epochs, steps_per_epoch, threads, evaluate, algorithm), "--out", run_dir,
    ]  # fmt: skip
    ref_cmd = [
        sys.executable, __file__, "--reference-loop", "--agents", "9",
        "--steps", str(epochs * steps_per_epoch), "--threads", str(threads),
        "--algorithm", algorithm,
    ]  # fmt: skip
    try:
        if together:
            result = _run_together({_NAMES[0]: train_cmd, _NAMES[1]: ref_cmd})
        else:
            result = {_NAMES[0]: _run(train_cmd), _NAMES[1]: _run(ref_cmd)}
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)
    for name, (wall, cpu) in result.items():
        print(f"{epochs} epochs, {name}: {wall:.1f} s wall, {cpu:.1f} s CPU", file=sys.stderr)
    return result


_NAMES = ("flockzoo train", "plain PyTorch loop")


def time_whole(
    epochs: int,
    steps_per_epoch: int,
    repeats: int,
    threads: int,
    marginal: bool = False,
    together: bool = False,
    evaluate: bool = False,
    algorithm: str = "td3",
) -> None:
    """Time `flockzoo train` and the reference loop as processes, alternately; print both.

    The ratio is the median over repeats of each back-to-back pair's ratio (the machine's
    speed drifts between pairs more than within one). With `marginal`, every repeat also
    runs both for one epoch, and the marginal ratio is (train_E - train_1) / (ref_E - ref_1):
    the cost of the epochs after the first, i.e. of a longer run, without the start-up
    (imports, first reset) both pay once. With `together` (and `threads` = 1 on a machine
    with two free cores) the two processes of a pair run at the same time, one core each,
    so that the host's speed changes, which on a shared VM move whole runs by 10-30 %,
    slow both alike. With `evaluate`, `flockzoo train` keeps its default per-epoch evaluation
    (what a user's run pays; the reference loop still evaluates nothing), against the target
    1.15x instead of 1.1x.
    """
    lengths = (1, epochs) if marginal else (epochs,)
    runs: dict[int, list[dict[str, tuple[float, float]]]] = {e: [] for e in lengths}
    load_start = os.getloadavg()
    for _ in range(repeats):
        for length in lengths:
            runs[length].append(
                _pair(length, steps_per_epoch, threads, together, evaluate, algorithm)
            )
    load_end = os.getloadavg()
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    how = "pairs run side by side, one core each" if together else "alternating repeats"
    flags = " ".join(_train_flags(epochs, steps_per_epoch, threads, evaluate, algorithm))
    target = "1.15x" if evaluate else "1.1x"
    print(f"`flockzoo train {flags}` against the plain loop of as many steps and "
          f"updates; {repeats} {how}, {date}, "
          f"load average {load_start[0]:.2f} at start, {load_end[0]:.2f} at end")  # fmt: skip
    print("")
    print("| epochs | process | wall, median [s] | wall, runs [s] | CPU time, median [s] |")
    print("|--:|---|--:|---|--:|")
    for length in lengths:
        for name in _NAMES:
            walls = ", ".join(f"{pair[name][0]:.1f}" for pair in runs[length])
            wall = statistics.median(pair[name][0] for pair in runs[length])
            cpu = statistics.median(pair[name][1] for pair in runs[length])
            print(f"| {length} | {name} | {wall:.1f} | {walls} | {cpu:.1f} |")
    print("")
    for which, label in ((0, "wall"), (1, "CPU time")):
        whole = [_ratio(runs[epochs][i], which) for i in range(repeats)]
        print(f"ratio flockzoo train / plain loop, {epochs} epochs, {label}: "
              f"{_median_of(whole)} (target <= {target})")  # fmt: skip
        if marginal:
            more = [_ratio(runs[epochs][i], which, runs[1][i]) for i in range(repeats)]
            print(f"marginal ratio (epochs 2-{epochs}), {label}: {_median_of(more)}")


def _ratio(pair: dict[str, tuple[float, float]], which: int, short: dict | None = None) -> float:
    """train / reference of one pair (`which`: 0 wall, 1 CPU); with `short`, of what each
    took beyond its run in `short`."""

    def cost(name: str) -> float:
        return pair[name][which] - (short[name][which] if short is not None else 0.0)

    return cost(_NAMES[0]) / cost(_NAMES[1])


def _median_of(values: list[float]) -> str:
    pairs = ", ".join(f"{v:.2f}" for v in values)
    return f"{statistics.median(values):.2f}x (pairs: {pairs})"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", nargs="+", type=int, default=[9, 100])
    parser.add_argument("--threads", nargs="+", type=int, default=[1])
    parser.add_argument(
        "--hidden", nargs="+", default=["256,256"], help="shared-actor widths, comma separated"
    )
    parser.add_argument(
        "--critic",
        nargs="+",
        default=["team"],
        choices=["centralized", "decentralized", "grid", "team"],
    )
    parser.add_argument(
        "--updates-per-step", nargs="+", type=float, default=[1.0], help="update-to-data ratios"
    )
    parser.add_argument(
        "--against-torchrl", action="store_true",
        help="update, replay and collector against TorchRL's DDPGLoss/SoftUpdate, ReplayBuffer, "
        "Collector",
    )  # fmt: skip
    parser.add_argument("--whole", action="store_true", help="whole-process comparison")
    parser.add_argument("--epochs", type=int, default=3, help="--whole: epochs (default 3)")
    parser.add_argument("--steps-per-epoch", type=int, default=1000, help="--whole: steps")
    parser.add_argument("--repeats", type=int, default=3, help="--whole: alternating repeats")
    parser.add_argument(
        "--marginal", action="store_true", help="--whole: one-epoch runs too (marginal ratio)"
    )
    parser.add_argument(
        "--together", action="store_true", help="--whole: run each pair at once, a core each"
    )
    parser.add_argument(
        "--with-eval", action="store_true",
        help="--whole: flockzoo train with its default per-epoch evaluation (target 1.15x)",
    )  # fmt: skip
    parser.add_argument(
        "--algorithm",
        choices=("td3", "ddpg"),
        default="td3",
        help="--whole: the algorithm of both processes (default td3, flockzoo train's default)",
    )
    parser.add_argument("--reference-loop", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, default=3000, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.reference_loop:
        reference_loop(args.agents[0], args.steps, args.threads[0], args.algorithm)
        return
    if args.against_torchrl:
        for agents in args.agents:
            torch.set_num_threads(args.threads[0])
            for hidden_text in args.hidden:
                hidden = tuple(int(h) for h in hidden_text.split(","))
                for critic in args.critic:
                    against_torchrl(agents, hidden, critic)
        return
    if args.whole:
        if args.marginal and args.epochs < 2:
            parser.error("--marginal needs --epochs 2 or more (it subtracts one-epoch runs)")
        time_whole(
            args.epochs,
            args.steps_per_epoch,
            args.repeats,
            args.threads[0],
            marginal=args.marginal,
            together=args.together,
            evaluate=args.with_eval,
            algorithm=args.algorithm,
        )
        return
    print(
        "| n | threads | actor hidden | critic | update [ms] | collector step [ms] | "
        "updates per step | 50k steps [min] |"
    )
    print("|--:|--:|---|---|--:|--:|--:|--:|")
    for agents in args.agents:
        for threads in args.threads:
            torch.set_num_threads(threads)
            step = time_collector_step(agents)
            for hidden_text in args.hidden:
                hidden = tuple(int(h) for h in hidden_text.split(","))
                for critic in args.critic:
                    update = time_update(agents, hidden, critic)
                    for ratio in args.updates_per_step:
                        total = 50_000 * (ratio * update + step) / 60
                        print(
                            f"| {agents} | {threads} | {hidden} | {critic} | "
                            f"{update * 1e3:.1f} | {step * 1e3:.2f} | {ratio:g} | {total:.1f} |"
                        )


if __name__ == "__main__":
    main()
