"""Door openings per episode of a DoorKey sweep's runs: the evaluation's, counted from MiniGrid's
state, and the training episodes', where the learner is farming or not.

    python experiments/farming.py SWEEP.toml [SWEEP.toml ...] [--runs-dir runs] [--after 100000]

prints one markdown row per finished run of the sweep files: its W (output, tie-break, whether W and Q
see the episode's helper returns, whether the helpers are paid under a budget, whether a helper
earned again where the episode already was is paid), helpers,
seed and evaluation episode set; the final evaluation's success rate and door openings per episode;
over the training episodes that started after `--after` env steps (the learner's epsilon is at its
floor from 60k on), the door openings per episode, the share of those episodes that opened the door
more than twice, and the most openings of one episode; and W's mean door weight over its last 10
updates (on the steps where the door opened). With `door_reward = "every"` every opening pays 1, so a
training episode's door return is its number of openings.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from prefmorl_cli.experiment.ids import run_id_for
from prefmorl_cli.experiment.store import open_run
from prefmorl_cli.experiment.sweeps import load_sweep


def rows(sweeps: list[Path], runs_dir: Path, after: int) -> list[dict]:
    out = []
    for path in sweeps:
        for config in load_sweep(path).configs:
            folder = runs_dir / run_id_for(config)
            if not (folder / "manifest.json").exists():
                continue
            run = open_run(folder)
            summary = run.manifest.get("summary") or {}
            if run.status != "finished":
                continue
            if config.task.env_kwargs.get("door_reward") != "every":
                raise SystemExit(
                    f"{path}: {run.run_id} does not pay every opening; its door return is not a count"
                )
            episodes = run.read_table("episodes")
            late = episodes[episodes["env_step"] > after]["return_door"].to_numpy()
            weights = run.read_table("weights")
            door = weights[weights["metric"] == "w_door"]
            last = door[door["update"] >= door["update"].max() - 9]["value"]
            out.append({
                "W": f"{config.learner.weight_output}, tie-break {config.learner.tie_break}"
                + (", helper returns seen" if config.learner.helper_returns_input else "")
                + (", helper budget" if config.learner.helper_budget else "")
                + (" (Q only)" if config.learner.helper_budget and not config.learner.helper_budget_fit
                   else "")
                + (", repeat seen" if config.learner.repeat_input else "")
                + {"paid": "", "unpaid": ", repeats unpaid",
                   "unpaid-to-q": ", repeats unpaid (Q only)"}[config.learner.helper_repeats],
                "helpers": ",".join(map(str, config.task.helpers or ())),
                "seed": config.seed, "episodes": config.eval_seed,
                "success": summary.get("success_rate", math.nan),
                "door (eval)": summary.get("door_openings", math.nan),
                "door (training)": float(late.mean()) if late.size else math.nan,
                "share > 2": float((late > 2).mean()) if late.size else math.nan,
                "most": int(late.max()) if late.size else 0,
                "w_door": float(last.mean()) if len(last) else math.nan,
            })  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("sweeps", nargs="+", type=Path)
    parser.add_argument("--runs-dir", type=Path, default=Path("runs"))
    parser.add_argument("--after", type=int, default=100_000)
    args = parser.parse_args()
    table = rows(args.sweeps, args.runs_dir, args.after)
    columns = list(table[0]) if table else []
    print("| " + " | ".join(columns) + " |")
    print("|" + "---|" * len(columns))
    for row in table:
        cells = [f"{v:.2f}" if isinstance(v, float) else str(v) for v in row.values()]
        print("| " + " | ".join(cells) + " |")
    by_variant: dict[tuple[str, str, int], list[dict]] = {}
    for row in table:
        by_variant.setdefault((row["W"], row["helpers"], row["episodes"]), []).append(row)
    for (name, helpers, episodes), group in by_variant.items():
        means = {k: np.mean([r[k] for r in group]) for k in ("success", "door (eval)", "door (training)")}
        print(f"\n{name}, helpers {helpers}, episodes {episodes}: {len(group)} seeds, "
              + ", ".join(f"{k} {v:.2f}" for k, v in means.items()))  # fmt: skip


if __name__ == "__main__":
    main()
