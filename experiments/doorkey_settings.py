"""How DoorKey's DQN settings were chosen, and why its greedy agents did worse than random play.

Two commands, both on the validation episodes (env seeds 2,000,000 + i) only, so that nothing here
looks at the evaluation episodes that docs/other-tasks.md reports:

    python experiments/doorkey_settings.py train OUT --method expert --gamma 0.95 --n-step 3 [--size 5]
        [--steps 150000] [--seeds 0,1,2]

trains the seeds of one setting together (the sweep's ensemble, one process), then plays each final
agent on 100 validation episodes under three evaluation protocols (greedy, epsilon 0.01, epsilon 0.05)
and prints, per seed, the success rate, the mean steps of the successful episodes and the mean door
openings; it saves each agent's Q-network to OUT/<tag>-s<seed>.pt and the numbers to OUT/<tag>.json.
Every other setting is sweeps/minigrid-doorkey.toml's (bootstrapped truncation, prefmorl's default
DQN; the door pays its first opening only); `--door every` gives the every-opening door.

    python experiments/doorkey_settings.py loops AGENT.pt [AGENT.pt ...] --gamma G [--size 5]

plays each saved agent greedily on the validation episodes and follows the env's full state (the
agent's cell and direction, the key, the door): a greedy policy on a deterministic env that fails
must revisit a state and then repeat itself to the time limit. For each failure it prints the
length of that cycle, the actions the cycle takes and what is in front of the agent, whether the
cycle's observations are aliased (one observation at two states of the episode), and the cycle's
largest Q-value and gap between the best two actions.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from prefmorl_cli import config as cfg
from prefmorl_cli.agents.dqn import DQN
from prefmorl_cli.envs.minigrid_doorkey import ACTION_NAMES, OBS_DIM
from prefmorl_cli.experiment.runner import training_process
from prefmorl_cli.tasks import resolve
from prefmorl_cli.tasks.minigrid_doorkey import make_env
from prefmorl_cli.training.evaluation import task_episodes
from prefmorl_cli.training.loop import train_together

PROTOCOLS = {"greedy": 0.0, "eps0.01": 0.01, "eps0.05": 0.05}
#: Seed offset of the generator of each agent's exploring evaluation steps (seed + EXPLORE_SEED).
EXPLORE_SEED = 12_345
EPISODES = 100


def config_for(args: argparse.Namespace, seed: int) -> cfg.TrainConfig:
    kwargs = {"size": args.size, "door_reward": args.door}
    task = cfg.TaskConfig(name="minigrid-doorkey", env_kwargs=kwargs)
    config = resolve(cfg.TrainConfig(method=args.method, seed=seed, total_steps=args.steps, task=task))
    settings = {
        "dqn.gamma": args.gamma,
        "dqn.n_step": args.n_step,
        "dqn.bootstrap_on_truncation": True,
        "eval_seed": cfg.VALIDATION_SEED,  # the run's own evaluations too: never the evaluation episodes
        "eval_every": args.steps,
    }
    return cfg.with_settings(config, settings)


def protocol(agent: DQN, epsilon: float, seed: int) -> Any:
    """The agent's greedy policy, or its epsilon-greedy one with a generator of its own."""
    if epsilon == 0:
        return agent.greedy
    rng = np.random.default_rng(seed + EXPLORE_SEED)
    return lambda obs: agent.act(obs, epsilon, rng)


def scored(agent: DQN, config: cfg.TrainConfig, seed: int) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for name, epsilon in PROTOCOLS.items():
        policy = protocol(agent, epsilon, seed)
        frame = task_episodes(policy, config, EPISODES, cfg.VALIDATION_SEED)
        won = frame["success"]
        row[name] = round(float(won.mean()), 2)
        row[f"{name}_steps"] = round(float(frame.loc[won, "length"].mean()), 1) if won.any() else None
        row[f"{name}_door_openings"] = round(float(frame["door_openings"].mean()), 2)
    return row


def train_command(args: argparse.Namespace) -> None:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    tag = f"{args.method}-size{args.size}-g{args.gamma:g}-n{args.n_step}-{args.steps}-door{args.door}"
    configs = [config_for(args, seed) for seed in seeds]
    start = time.perf_counter()
    results = train_together(configs)
    seconds = time.perf_counter() - start
    report: dict[str, Any] = {"tag": tag, "train_seconds": round(seconds, 1), "seeds": {}}
    for seed, config, result in zip(seeds, configs, results, strict=True):
        torch.save(result.agent.state_dict(), out / f"{tag}-s{seed}.pt")
        report["seeds"][seed] = row = scored(result.agent, config, seed)
        print(seed, json.dumps(row), flush=True)
    print(f"{tag}: trained in {seconds:.0f} s")
    (out / f"{tag}.json").write_text(json.dumps(report, indent=1))


def state_of(env: Any) -> tuple:
    grid_env, door = env.minigrid_env, env._door
    x, y = (int(v) for v in grid_env.agent_pos)
    return (x, y, int(grid_env.agent_dir), grid_env.carrying is not None, bool(door.is_open), door.is_locked)


def in_front(env: Any) -> str:
    grid_env = env.minigrid_env
    cell = grid_env.grid.get(*grid_env.front_pos)
    if cell is None:
        return "empty"
    if cell.type == "door" and not cell.is_open:
        return "door (locked)" if cell.is_locked else "door (closed)"
    return cell.type


def loops(path: str, gamma: float, size: int) -> dict[str, Any]:
    agent = DQN(OBS_DIM, len(ACTION_NAMES), cfg.DQNConfig(gamma=gamma))
    agent.load_state_dict(torch.load(path))
    wins, lengths, actions, fronts, aliased, q_max, q_gap = 0, [], {}, {}, 0, [], []
    for i in range(EPISODES):
        env = make_env(size=size)
        obs, _ = env.reset(seed=cfg.VALIDATION_SEED + i)
        first_visit: dict[tuple, int] = {}
        states, views = [], []
        while (state := state_of(env)) not in first_visit:
            first_visit[state] = len(states)
            states.append(state)
            views.append(obs)
            obs, _, terminated, truncated, _ = env.step(int(agent.greedy(obs[None])[0]))
            if terminated or truncated:
                break
        if terminated:
            wins += 1
            continue
        if state not in first_visit:  # truncated before any state came back (a path longer than max_steps)
            continue
        cycle = np.stack(views[first_visit[state] :])
        lengths.append(len(cycle))
        fronts[in_front(env)] = fronts.get(in_front(env), 0) + 1
        q = agent.q_values_numpy(cycle)
        for a in q.argmax(axis=1).tolist():
            actions[ACTION_NAMES[a]] = actions.get(ACTION_NAMES[a], 0) + 1
        top = np.sort(q, axis=1)
        q_max.append(float(top[:, -1].mean()))
        q_gap.append(float((top[:, -1] - top[:, -2]).mean()))
        at: dict[bytes, set] = {}
        for s, view in zip(states, views, strict=True):
            at.setdefault(view.tobytes(), set()).add(s)
        aliased += any(len(at[view.tobytes()]) > 1 for view in cycle)
    return {
        "agent": path,
        "greedy_success": wins / EPISODES,
        "failures_in_a_cycle": len(lengths),
        "cycle_lengths": sorted(lengths),
        "cycle_actions": actions,
        "in_front_at_the_end": fronts,
        "cycles_with_an_aliased_view": aliased,
        "mean_max_q_on_the_cycle": round(float(np.mean(q_max)), 4) if q_max else None,
        "mean_gap_best_two_on_the_cycle": round(float(np.mean(q_gap)), 6) if q_gap else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    commands = parser.add_subparsers(dest="command", required=True)
    t = commands.add_parser("train")
    t.add_argument("out")
    t.add_argument("--method", choices=cfg.METHODS, default="expert")
    t.add_argument("--gamma", type=float, default=0.95)
    t.add_argument("--n-step", type=int, default=3)
    t.add_argument("--size", type=int, default=5)
    t.add_argument("--steps", type=int, default=150_000)
    t.add_argument("--seeds", default="0,1,2")
    t.add_argument("--door", choices=("every", "first"), default="first")
    lp = commands.add_parser("loops")
    lp.add_argument("agents", nargs="+")
    lp.add_argument("--gamma", type=float, required=True)
    lp.add_argument("--size", type=int, default=5)
    args = parser.parse_args()
    training_process()
    if args.command == "train":
        train_command(args)
    else:
        for path in args.agents:
            print(json.dumps(loops(path, args.gamma, args.size)), flush=True)


if __name__ == "__main__":
    main()
