"""Digests of eleven realistic training runs, to show that a speed change leaves every result bit for bit.

Run it before and after a change and compare the two JSON files; they must be equal:

    python experiments/run_digests.py before.json   # on the old commit
    python experiments/run_digests.py after.json    # on the new one

Each digest (`TrainResult.digest`) covers a run's frames (episodes, W's updates, evaluations), its
Q-network and Adam state and, for pmorl, W's parameters and W's Adam state. The runs span the paths
the training loop takes: 5 pmorl seeds trained together and one alone, dqn, expert, `tuned`,
prioritised replay, 3-step targets, window pairs, W(s) on two objectives, the NumPy W fit and the
torch DQN. Digests depend on the CPU kind (docs/runs.md#reproducibility): compare files from one
machine. About two minutes on one core.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace

from prefmorl_cli.config import PAPER_LEARNER, TaskConfig, TrainConfig, with_settings
from prefmorl_cli.experiment.runner import training_process
from prefmorl_cli.training.loop import train_together


def cases(steps: int) -> dict[str, list[TrainConfig]]:
    # The paper's W: the runs these digests were first taken of (the defaults' W came later).
    base = with_settings(
        TrainConfig(total_steps=steps, seed=0, eval_every=20_000, eval_episodes=20), PAPER_LEARNER
    )
    short = replace(base, total_steps=15_000)
    wide = replace(base.dqn, hidden=(128, 128))
    return {
        "pmorl, 5 seeds": [replace(base, seed=i, total_steps=steps // 3) for i in range(5)],
        "pmorl, 1 seed": [base],
        "dqn": [replace(base, method="dqn", total_steps=20_000)],
        "expert, 2 seeds": [replace(base, method="expert", total_steps=20_000, seed=i) for i in range(2)],
        "tuned, 2 seeds": [
            replace(
                base,
                total_steps=20_000,
                seed=i,
                dqn=wide,
                learner=replace(base.learner, helper_weight_max=4.0),
            )
            for i in range(2)
        ],
        "prioritised replay": [replace(short, dqn=replace(base.dqn, prioritized_replay=True))],
        "3-step targets": [replace(short, dqn=replace(base.dqn, n_step=3))],
        "windows L=10": [replace(short, learner=replace(base.learner, segment_length=10))],
        "W(s), 2 objectives": [
            replace(
                short, task=TaskConfig(helpers=(1,)), learner=replace(base.learner, weight_inputs="state")
            )
        ],
        "NumPy W fit": [replace(short, learner=replace(base.learner, backend="numpy"))],
        "torch DQN": [replace(base, total_steps=8_000, dqn=replace(base.dqn, backend="torch"))],
    }


def main(path: str, steps: int = 60_000) -> None:
    training_process()
    digests = {}
    for name, configs in cases(steps).items():
        results = train_together(configs)
        digests[name] = [r.digest() for r in results]
        print(name, digests[name], flush=True)
    with open(path, "w") as out:
        json.dump(digests, out, indent=1)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "digests.json")
