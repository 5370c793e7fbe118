"""Training throughput: one DDPG update and one collector step, at n = 9 and n = 100.

    python benchmarks/bench_train.py [--agents 9 100] [--threads 1 2] [--hidden 256,256 128,128]
        [--critic team robot] [--updates-per-step 1 0.5]

Times (medians of 5 repeats of 10 updates) one full update of the trainer
(`Learner.update`: actor and critic losses, backward, both Adam steps, the Polyak target
update) on a fixed replay batch of 32, and one step of the trainer's collector (batched env +
actor + exploration noise). The paper's budget is 50,000 steps with one update each, so a
run costs about ``50,000 * (updates_per_step * update + step)``.

Whole process (issue 13 goal 3)::

    python benchmarks/bench_train.py --whole [--epochs 3] [--steps-per-epoch 1000] [--repeats 3]

times, as separate processes run alternately, (a) ``flockzoo train --agents 9 --epochs E
--steps-per-epoch S --eval-every 0`` (default recipe, no per-epoch evaluation: the reference
has none) and (b) the reference: a plain eager-PyTorch DDPG loop in a fresh interpreter
(``--reference-loop``) that does the same work with the same networks and nothing else: it
imports torch and the simulator core (no TorchRL), steps one `BatchedFlock` world E x S
times with the shared actor plus Gaussian noise, keeps the transitions in preallocated
tensors, and after the same warm-up does the same number of updates (batch 32, the local
critic's TD(0) target with target networks, both Adam steps, the Polyak update). It reports
the median of each and the ratio (a) / (b).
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
    from flockzoo.training import TrainConfig, builders
    from flockzoo.training.update import Learner

    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(agents=agents, actor_hidden=hidden, critic=critic, env_options=options)
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    learner = Learner.build(config, actor, critic)
    learner.actor_warmup_updates = 0  # every timed update trains both networks
    with torch.no_grad():
        batch = env.rollout(40, actor, break_when_any_done=False)
    batch = builders.team_transitions(
        batch,
        config.reward_scale,
        config.reward_offset,
        config.critic,
        goal_value=config.derived.goal_value,
    )[:32]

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


def time_collector_step(agents: int, repeats: int = 5) -> float:
    """Median seconds of one collector step (one env step of one world)."""
    from flockzoo.training import TrainConfig, builders

    config = TrainConfig(agents=agents)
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


def reference_loop(agents: int, steps: int, threads: int) -> None:
    """The plain eager-PyTorch DDPG run the whole-process comparison divides by (module
    docstring): the trainer's default recipe (local critic, per-robot rewards, actor widths
    (256, 256), batch 32, warm-up 100 steps, 50 steps then 50 updates, gamma 0.9, tau 0.005,
    Adam 3e-4, noise sigma 0.2), written out without TorchRL."""
    import copy

    from torch import nn

    from flockzoo.actor_net import SharedActorNet, mlp_layers
    from flockzoo.batched import BatchedFlock

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    env = BatchedFlock(1, agents, "open", per_agent_reward=True, seed=0)
    obs_dim, hidden = env.obs_dim, (256, 256)
    actor = SharedActorNet(obs_dim, hidden)
    critic = nn.Sequential(*mlp_layers(obs_dim + 2, hidden, 1))
    actor_target, critic_target = copy.deepcopy(actor), copy.deepcopy(critic)
    optim_actor = torch.optim.Adam(actor.parameters(), lr=3e-4)
    optim_critic = torch.optim.Adam(critic.parameters(), lr=3e-4)
    gamma, tau, batch, warmup, every = 0.9, 0.005, 32, 100, 50
    o_buf = torch.empty((steps, agents, obs_dim))
    a_buf = torch.empty((steps, agents, 2))
    r_buf = torch.empty((steps, agents, 1))
    o2_buf = torch.empty((steps, agents, obs_dim))
    d_buf = torch.empty((steps, 1, 1))
    pairs = list(zip(actor.parameters(), actor_target.parameters(), strict=True))
    pairs += list(zip(critic.parameters(), critic_target.parameters(), strict=True))

    def update() -> None:
        idx = torch.randint(0, filled, (batch,))
        o, a, r, o2, d = o_buf[idx], a_buf[idx], r_buf[idx], o2_buf[idx], d_buf[idx]
        with torch.no_grad():
            q2 = critic_target(torch.cat((o2, actor_target(o2)), -1))
            target = r + gamma * (1.0 - d) * q2
        loss_value = (critic(torch.cat((o, a), -1)) - target).pow(2).mean()
        for p in critic.parameters():
            p.requires_grad_(False)
        loss_actor = -critic(torch.cat((o, actor(o)), -1)).mean()
        for p in critic.parameters():
            p.requires_grad_(True)
        optim_actor.zero_grad()
        optim_critic.zero_grad()
        (loss_value + loss_actor).backward()
        optim_critic.step()
        optim_actor.step()
        with torch.no_grad():
            for p, t in pairs:
                t.lerp_(p, tau)

    obs = env.reset()[0]
    filled = 0
    for t in range(steps):
        with torch.no_grad():
            action = (actor(obs) + 0.2 * torch.randn(agents, 2)).clamp(-1.0, 1.0)
        out = env.step(action.unsqueeze(0))
        o_buf[t], a_buf[t], r_buf[t, :, 0], o2_buf[t] = obs, action, out.reward[0], out.obs[0]
        d_buf[t] = float(out.terminated[0])
        done = bool(out.terminated[0] | out.truncated[0])
        obs = env.reset()[0] if done else out.obs[0]
        filled = t + 1
        if filled % every == 0 and filled >= warmup:
            for _ in range(every):
                update()


def time_whole(epochs: int, steps_per_epoch: int, repeats: int, threads: int) -> None:
    """Time `flockzoo train` and the reference loop as processes, alternately; print both."""
    env = dict(os.environ)
    train_cmd = [
        sys.executable, "-m", "flockzoo.cli", "train", "--agents", "9",
        "--epochs", str(epochs), "--steps-per-epoch", str(steps_per_epoch),
        "--eval-every", "0", "--threads", str(threads),
    ]  # fmt: skip
    ref_cmd = [
        sys.executable, __file__, "--reference-loop", "--agents", "9",
        "--steps", str(epochs * steps_per_epoch), "--threads", str(threads),
    ]  # fmt: skip
    names = ("flockzoo train", "plain PyTorch loop")
    wall: dict[str, list[float]] = {name: [] for name in names}
    cpu: dict[str, list[float]] = {name: [] for name in names}
    load_start = os.getloadavg()
    for _ in range(repeats):
        for name, cmd in zip(names, (train_cmd, ref_cmd), strict=True):
            run_dir = tempfile.mkdtemp(prefix="bench_train_")
            full = [*cmd, "--out", run_dir] if name == names[0] else cmd
            used = resource.getrusage(resource.RUSAGE_CHILDREN)
            start = time.perf_counter()
            subprocess.run(full, check=True, env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)  # fmt: skip
            wall[name].append(time.perf_counter() - start)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpu[name].append(after.ru_utime + after.ru_stime - used.ru_utime - used.ru_stime)
            shutil.rmtree(run_dir, ignore_errors=True)
            print(f"{name}: {wall[name][-1]:.1f} s wall, {cpu[name][-1]:.1f} s CPU",
                  file=sys.stderr)  # fmt: skip
    load_end = os.getloadavg()
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"`flockzoo train --agents 9 --epochs {epochs} --steps-per-epoch {steps_per_epoch} "
          f"--eval-every 0 --threads {threads}` against the plain loop of as many steps and "
          f"updates; {repeats} alternating repeats, {date}, "
          f"load average {load_start[0]:.2f} at start, {load_end[0]:.2f} at end")  # fmt: skip
    print("")
    print("| process | wall, median [s] | wall, runs [s] | CPU time, median [s] |")
    print("|---|--:|---|--:|")
    for name in names:
        print(f"| {name} | {statistics.median(wall[name]):.1f} | "
              f"{', '.join(f'{v:.1f}' for v in wall[name])} | "
              f"{statistics.median(cpu[name]):.1f} |")  # fmt: skip
    ratio = statistics.median(wall[names[0]]) / statistics.median(wall[names[1]])
    ratio_cpu = statistics.median(cpu[names[0]]) / statistics.median(cpu[names[1]])
    print("")
    print(f"ratio flockzoo train / plain loop: {ratio:.2f}x wall, {ratio_cpu:.2f}x CPU time "
          "(target <= 1.1x)")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--agents", nargs="+", type=int, default=[9, 100])
    parser.add_argument("--threads", nargs="+", type=int, default=[1])
    parser.add_argument(
        "--hidden", nargs="+", default=["256,256"], help="shared-actor widths, comma separated"
    )
    parser.add_argument("--critic", nargs="+", default=["team"], choices=["team", "robot", "local"])
    parser.add_argument(
        "--updates-per-step", nargs="+", type=float, default=[1.0], help="update-to-data ratios"
    )
    parser.add_argument("--whole", action="store_true", help="whole-process comparison")
    parser.add_argument("--epochs", type=int, default=3, help="--whole: epochs (default 3)")
    parser.add_argument("--steps-per-epoch", type=int, default=1000, help="--whole: steps")
    parser.add_argument("--repeats", type=int, default=3, help="--whole: alternating repeats")
    parser.add_argument("--reference-loop", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--steps", type=int, default=3000, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.reference_loop:
        reference_loop(args.agents[0], args.steps, args.threads[0])
        return
    if args.whole:
        time_whole(args.epochs, args.steps_per_epoch, args.repeats, args.threads[0])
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
