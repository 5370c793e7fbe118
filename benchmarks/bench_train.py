"""Training throughput: one DDPG update and one collector step, at n = 9 and n = 100.

    python benchmarks/bench_train.py [--agents 9 100] [--threads 1 2] [--hidden 256,256 128,128]
        [--critic team robot] [--updates-per-step 1 0.5]

Times (medians of 5 repeats of 10 updates) one full update of the trainer's loss (actor and
critic losses, backward, both Adam steps, the Polyak target update) on a fixed replay batch of
32, and one step of the trainer's collector (batched env + actor + exploration noise). The
paper's budget is 50,000 steps with one update each, so a run costs about
``50,000 * (updates_per_step * update + step)``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from flockzoo.training import TrainConfig, builders


def time_update(
    agents: int, hidden: tuple[int, ...], critic: str = "team", repeats: int = 5
) -> float:
    """Median seconds of one DDPG update."""
    options = {"per_agent_reward": True} if critic != "team" else {}
    config = TrainConfig(agents=agents, actor_hidden=hidden, critic=critic, env_options=options)
    env = builders.make_env(config)
    actor = builders.make_actor(config, env.core.obs_dim)
    critic = builders.make_critic_module(config, env.core.state_shape[-1], env.core.obs_dim)
    loss, target = builders.make_loss(config, actor, critic)
    optim = torch.optim.Adam(loss.parameters(), lr=config.lr_actor)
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
        out = loss(batch)
        optim.zero_grad()
        (out["loss_actor"] + out["loss_value"]).backward()
        optim.step()
        target.step()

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
    args = parser.parse_args()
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
