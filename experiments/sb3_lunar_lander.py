"""Stable-Baselines3's DQN with the RL Baselines3 Zoo's LunarLander config against prefmorl's designer row.

The Zoo's `hyperparams/dqn.yml` (entry `LunarLander-v3`, commit 22e3ff2 of DLR-RM/rl-baselines3-zoo)
is trained by SB3's own `DQN` on Gymnasium's `LunarLander-v3`; prefmorl's `expert` with Gymnasium's
weighting (1, 1, 0.3, 0.03) on `mo-lunar-lander-v3` with the same settings mapped is the designer's
row of sweeps/mo-lunar-lander.toml. Both greedy agents are scored by prefmorl's evaluation on the
same episodes (`mo-lunar-lander-v3`, env seeds eval_seed + i, the designer's runs' own evaluation
episodes), the LunarLander return being the reward vector summed by (1, 1, 0.3, 0.03). Each SB3
agent is also played on Gymnasium's `LunarLander-v3` with the same seeds, and the largest gap
between the two returns of an episode is printed: the two envs are the same game seed for seed.

    python experiments/sb3_lunar_lander.py train --seeds 0 1 2 3 4 --steps 100000 --out runs/sb3-ll
    python experiments/sb3_lunar_lander.py table --sb3 runs/sb3-ll --runs-dir runs --steps 100000

`train` writes one JSON per seed into `--out` (atomically; a seed already there is skipped), with
its per-episode LunarLander returns; `table` prints the Markdown table of docs/other-tasks.md: per
seed, each side's mean with its 95% t interval, and the difference prefmorl - SB3 with Welch's
interval. Torch and BLAS run on one thread, as prefmorl's sweep workers do.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np

from prefmorl_cli.analysis.compare import summary_metric
from prefmorl_cli.analysis.statistics import difference_ci, mean_ci
from prefmorl_cli.bench import ZOO_LUNAR_LANDER_DQN
from prefmorl_cli.config import VALIDATION_SEED, TrainConfig
from prefmorl_cli.experiment.runner import load_agent
from prefmorl_cli.experiment.store import open_run, run_id_for
from prefmorl_cli.experiment.sweeps import load_sweep
from prefmorl_cli.tasks import task_of
from prefmorl_cli.training.evaluation import task_episodes

ROOT = Path(__file__).resolve().parent.parent
SWEEP = ROOT / "sweeps" / "mo-lunar-lander.toml"
#: RL Baselines3 Zoo, hyperparams/dqn.yml, `LunarLander-v3` (lines 58-71 at commit
#: 22e3ff2450fd92033f7f032915e1f64894a09584); n_timesteps 1e5 is the budget (`--steps`).
ZOO_DQN = ZOO_LUNAR_LANDER_DQN
GYM_ID = "LunarLander-v3"


def designer_configs(steps: int, sweep: Path = SWEEP) -> list[TrainConfig]:
    """The sweep's designer runs (expert (1, 1, 0.3, 0.03) on the evaluation episodes) at `steps`."""
    configs = [
        c
        for c in load_sweep(sweep).configs
        if c.method == "expert"
        and c.total_steps == steps
        and tuple(c.expert_weights) == (1.0, 1.0, 0.3, 0.03)
        and c.eval_seed == TrainConfig.eval_seed
    ]
    if not configs:
        sys.exit(f"{sweep} has no designer row at {steps:,} steps")
    return sorted(configs, key=lambda c: c.seed)


def lunar_lander_returns(config: TrainConfig, episodes: Any) -> np.ndarray:
    """Each episode's LunarLander return: the reward vector's returns summed by the task's weights."""
    task = task_of(config)
    weights = task.scalar_weights
    assert weights is not None
    columns = [f"return_{name}" for name in task.objective_names]
    return episodes[columns].to_numpy() @ np.asarray(weights)


def gym_returns(policy: Any, seeds: list[int]) -> np.ndarray:
    """Returns of `policy` on Gymnasium's own LunarLander-v3, one episode per seed, side by side."""
    import gymnasium as gym

    venv = gym.vector.SyncVectorEnv([lambda: gym.make(GYM_ID)] * len(seeds))
    try:
        obs, _ = venv.reset(seed=seeds)
        totals = np.zeros(len(seeds))
        running = np.ones(len(seeds), dtype=bool)
        while running.any():
            obs, reward, terminated, truncated, _ = venv.step(policy(obs))
            totals[running] += reward[running]
            running &= ~(terminated | truncated)
    finally:
        venv.close()
    return totals


def train_seed(seed: int, steps: int, config: TrainConfig) -> dict[str, Any]:
    """Train SB3's DQN with the Zoo's config on LunarLander-v3 and score it on `config`'s episodes."""
    import gymnasium as gym
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN

    torch.set_num_threads(1)
    model = DQN("MlpPolicy", gym.make(GYM_ID), seed=seed, device="cpu", verbose=0, **ZOO_DQN)
    start, cpu_start = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    seconds, cpu_seconds = time.perf_counter() - start, time.process_time() - cpu_start

    @torch.no_grad()
    def greedy(obs: np.ndarray) -> np.ndarray:
        return model.q_net(torch.as_tensor(np.asarray(obs, dtype=np.float32))).argmax(dim=1).numpy()

    return {
        **scores(greedy, config),
        "seed": seed,
        "steps": steps,
        "seconds": seconds,
        # CPU time of this process: env steps per CPU second are steps per core whatever else runs.
        "cpu_seconds": cpu_seconds,
        "stable_baselines3": stable_baselines3.__version__,
    }


def scores(greedy: Any, config: TrainConfig) -> dict[str, Any]:
    """A greedy agent's scores on `config`'s evaluation episodes: on mo-lunar-lander-v3 by prefmorl's
    evaluation (`return`: the vector summed by (1, 1, 0.3, 0.03)), and Gymnasium's own LunarLander
    return on LunarLander-v3 with the same seeds (`gym_return`). The two differ on the last step:
    Gymnasium pays the +-100 alone there, MO-Gymnasium's vector that step's shaping and fuel too."""
    episodes = task_episodes(greedy, config, config.eval_episodes, config.eval_seed)
    returns = lunar_lander_returns(config, episodes)
    gym = gym_returns(greedy, episodes["seed"].tolist())
    return {
        "eval_seed": config.eval_seed,
        "episodes": len(returns),
        "return": float(returns.mean()),
        "gym_return": float(gym.mean()),
        "landing_rate": float(episodes["success"].mean()),
        "primary_return": float(episodes["return_landing"].mean()),
        "episode_returns": returns.tolist(),
        "episode_gym_returns": gym.tolist(),
    }


def train_command(args: argparse.Namespace) -> None:
    config = designer_configs(args.steps, args.sweep)[0]
    args.out.mkdir(parents=True, exist_ok=True)
    for seed in args.seeds:
        path = args.out / f"sb3-dqn-s{seed}-{args.steps}.json"
        if path.exists():
            print(f"seed {seed}: {path} exists, skipped")
            continue
        record = train_seed(seed, args.steps, config)
        temp = path.with_name(f".{path.name}.tmp")
        temp.write_text(json.dumps(record, indent=1))
        os.replace(temp, path)
        print(
            f"seed {seed}: LunarLander return {record['return']:.1f}, landing rate "
            f"{record['landing_rate']:.2f}, {record['seconds']:.0f} s "
            f"({steps_per_second(record):.0f} env steps/s, "
            f"{record['steps'] / record['cpu_seconds']:.0f} per CPU second); Gymnasium's own "
            f"LunarLander-v3 return on the same seeds {record['gym_return']:.1f}"
        )


def steps_per_second(record: dict[str, Any]) -> float:
    return record["steps"] / record["seconds"]


def prefmorl_row(config: TrainConfig, runs_dir: Path, eval_seed: int | None = None) -> dict[str, Any] | None:
    """The run's final scores on its own evaluation episodes (checked against its stored final
    evaluation), or None while it has not finished; with `eval_seed` on the episodes from that env
    seed instead: the validation episodes (`VALIDATION_SEED`), which no reported number is made on,
    or the evaluation episodes for a run trained on others (best-fixed's)."""
    path = runs_dir / run_id_for(config)
    if not (path / "manifest.json").exists():
        return None
    run = open_run(path)
    if run.status != "finished":
        return None
    agent, _ = load_agent(run)
    if eval_seed is not None:
        return scores(agent.greedy, dataclasses.replace(config, eval_seed=eval_seed))
    row = scores(agent.greedy, config)
    stored = summary_metric(run.manifest["summary"], config, "return")
    if not np.isclose(row["return"], stored, rtol=0, atol=1e-6 * max(1.0, abs(stored))):
        sys.exit(f"{run.run_id}: its agent scores {row['return']} here, its final evaluation {stored}")
    return row


def table_command(args: argparse.Namespace) -> None:
    configs = designer_configs(args.steps, args.sweep)
    episodes = VALIDATION_SEED if args.validation else None
    ours = {c.seed: row for c in configs if (row := prefmorl_row(c, args.runs_dir, episodes)) is not None}
    theirs = {}
    for path in (
        sorted(args.sb3.glob(f"sb3-dqn-s*-{args.steps}.json")) if args.sb3 and not args.validation else []
    ):
        record = json.loads(path.read_text())
        theirs[record["seed"]] = record
    seeds = sorted(set(theirs) | set(ours))
    kind, first = ("validation", VALIDATION_SEED) if args.validation else ("evaluation", configs[0].eval_seed)
    print(
        f"{args.steps:,} env steps; {configs[0].eval_episodes} {kind} episodes (env seeds {first:,} + i). "
        "LunarLander return: Gymnasium's LunarLander-v3 return (and in brackets the mo-lunar-lander-v3 "
        "vector summed by (1, 1, 0.3, 0.03)); landing rate.\n"
    )
    print("| seed | SB3 DQN: return | landing rate | prefmorl expert: return | landing rate |")
    print("|---|---|---|---|---|")

    def cell(row: dict[str, Any] | None) -> str:
        if row is None:
            return "- | -"
        solved = " *" if row["gym_return"] >= 200 else ""
        return f"{row['gym_return']:.1f}{solved} ({row['return']:.1f}) | {row['landing_rate']:.2f}"

    for seed in seeds:
        print(f"| {seed} | {cell(theirs.get(seed))} | {cell(ours.get(seed))} |")
    print("\n(* solved: Gymnasium's return >= 200)\n")
    sides = {"SB3": theirs, "prefmorl": ours}
    for key in ("gym_return", "return", "landing_rate"):
        values = {name: np.array([row[key] for row in side.values()]) for name, side in sides.items()}
        for name, x in values.items():
            if len(x):
                low, high = mean_ci(x)
                solved = f", solved on {int((x >= 200).sum())} of {len(x)}" if key == "gym_return" else ""
                print(
                    f"{key}, {name}: mean {x.mean():.2f} [{low:.2f}, {high:.2f}] over {len(x)} seeds{solved}"
                )
        if len(values["SB3"]) and len(values["prefmorl"]):
            diff, low, high = difference_ci(values["prefmorl"], values["SB3"])
            print(f"{key}, prefmorl - SB3: {diff:.2f} [{low:.2f}, {high:.2f}] (Welch, 95%)")
    if theirs:
        speed = np.mean([steps_per_second(r) for r in theirs.values()])
        per_core = np.mean([r["steps"] / r["cpu_seconds"] for r in theirs.values()])
        print(f"SB3 trained at {speed:.0f} env steps/s on average, {per_core:.0f} per CPU second")


def row_label(config: TrainConfig) -> str:
    """A sweep row's name: the method, with the helpers pmorl sees or the weights expert uses."""
    if config.method == "pmorl":
        helpers = "every helper" if len(config.objective_indices) == 4 else "shaping only"
        return f"pmorl, {helpers}"
    if config.method == "expert":
        weights = ", ".join(f"{w:g}" for w in config.expert_weights)
        return f"expert ({weights})" + (
            ", validation episodes" if config.eval_seed != TrainConfig.eval_seed else ""
        )
    return "dqn (landing only)"


def best_fixed(configs: list[TrainConfig], runs_dir: Path) -> tuple[str, dict[int, dict[str, Any]]] | None:
    """best-fixed: of the fixed weightings trained on the validation episodes (and the designer's, on
    the same seeds replayed there), the one of the highest mean LunarLander return on the validation
    episodes, with its runs scored on the evaluation episodes; None until every candidate finished."""
    chosen_on = sorted({c.seed for c in configs if c.method == "expert" and c.eval_seed == VALIDATION_SEED})
    candidates: dict[tuple[float, ...], list[TrainConfig]] = {}
    for config in configs:
        if config.method == "expert" and config.seed in chosen_on:
            candidates.setdefault(tuple(config.expert_weights), []).append(config)
    means: dict[tuple[float, ...], float] = {}
    for weights, members in candidates.items():
        validation = [prefmorl_row(c, runs_dir, VALIDATION_SEED) for c in members]
        if len(validation) != len(chosen_on) or any(v is None for v in validation):
            return None
        means[weights] = float(np.mean([v["gym_return"] for v in validation]))
    if not means:
        return None
    for weights, mean in means.items():
        print(f"best-fixed candidate ({', '.join(f'{w:g}' for w in weights)}): validation return {mean:.2f}")
    weights = max(means, key=lambda w: means[w])
    reported = {c.seed: prefmorl_row(c, runs_dir, TrainConfig.eval_seed) for c in candidates[weights]}
    return f"best-fixed: ({', '.join(f'{w:g}' for w in weights)}) †", reported


def rows_command(args: argparse.Namespace) -> None:
    """Every row of the sweep at `--steps` with finished runs: per seed and mean, against the designer's."""
    rows: dict[str, dict[int, dict[str, Any]]] = {}
    configs = [c for c in load_sweep(args.sweep).configs if c.total_steps == args.steps]
    for config in configs:
        validation = config.eval_seed != TrainConfig.eval_seed  # trained on the validation episodes
        row = prefmorl_row(config, args.runs_dir, VALIDATION_SEED if validation else None)
        if row is not None:
            rows.setdefault(row_label(config), {})[config.seed] = row
    chosen = best_fixed(configs, args.runs_dir)
    if chosen is not None:
        rows[chosen[0]] = chosen[1]
    designer = rows.get("expert (1, 1, 0.3, 0.03)", {})
    print(
        f"{args.steps:,} env steps; final greedy agents; LunarLander return: Gymnasium's (LunarLander-v3).\n"
    )
    print("| row | seeds | LunarLander return | landing rate | primary return | return minus designer's |")
    print("|---|---|---|---|---|---|")
    for label, seeds in rows.items():
        cells = []
        for key in ("gym_return", "landing_rate", "primary_return"):
            x = np.array([r[key] for r in seeds.values()])
            low, high = mean_ci(x)
            cells.append(f"{x.mean():.2f} [{low:.2f}, {high:.2f}]")
        x = np.array([r["gym_return"] for r in seeds.values()])
        y = np.array([r["gym_return"] for r in designer.values()])
        diff, low, high = difference_ci(x, y)
        solved = int((x >= 200).sum())
        print(
            f"| {label} | {len(x)} ({solved} solved) | {' | '.join(cells)} "
            f"| {diff:.2f} [{low:.2f}, {high:.2f}] |"
        )
    print()
    for label, seeds in rows.items():
        per_seed = ", ".join(
            f"{s}: {r['gym_return']:.1f} ({r['landing_rate']:.2f})" for s, r in sorted(seeds.items())
        )
        print(f"{label}, per seed, return (landing rate): {per_seed}")
    if chosen is not None:
        print("\n† best-fixed: chosen on its seeds' validation episodes, reported on the evaluation episodes")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    train = commands.add_parser("train", help="train SB3's DQN on each seed and score it")
    train.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    train.add_argument("--out", type=Path, required=True)
    table = commands.add_parser("table", help="the comparison table of the stored runs")
    table.add_argument("--sb3", type=Path, help="the folder `train` wrote (none: prefmorl's side only)")
    table.add_argument("--runs-dir", type=Path, default=Path("runs"))
    table.add_argument(
        "--validation", action="store_true", help="score prefmorl's agents on the validation episodes instead"
    )
    rows = commands.add_parser(
        "rows", help="every row of the sweep with finished runs, against the designer's"
    )
    rows.add_argument("--runs-dir", type=Path, default=Path("runs"))
    for command in (train, table, rows):
        command.add_argument("--steps", type=int, default=100_000)
        command.add_argument("--sweep", type=Path, default=SWEEP)
    args = parser.parse_args(argv)
    {"train": train_command, "table": table_command, "rows": rows_command}[args.command](args)


if __name__ == "__main__":
    main()
