"""How large a share of a pmorl job the matrix products could be if nothing but learning took time.

`prefmorl bench train` reports the products' share of a whole job's wall time. This script asks how
high that share could go with the learning steps kept as they are (the NumPy Q ensemble's update,
W's Bradley-Terry fit in torch autograd, which the stored results are made of) and everything else
(the env, replay sampling, W's reward, acting, the records, the loop) taking no time at all.

It trains one default pmorl seed while the bench counts its work (Q updates and W steps per env
step, W's mean event rows), keeps the run's last trajectory buffer and W, and then, five times
over, times in turn: the Q update of a 5-member and of a 1-member ensemble on replay-shaped
batches; W's fit round on the run's own trajectories (pairs drawn, labelled and scored as in
training) and W's step alone (forward, loss, backward, Adam, without drawing and scoring the
pairs); and the matrix products of each, timed alone as the bench times them. The shares are taken
within each round, so the machine's swings in speed cancel out.

    python experiments/products_bound.py [env steps, default 50000]
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from prefmorl_cli import bench
from prefmorl_cli.agents.numpy_ensemble import EnsembleBatch, QEnsemble
from prefmorl_cli.config import TrainConfig
from prefmorl_cli.envs.delivery import N_ACTIONS, OBS_DIM
from prefmorl_cli.experiment.runner import training_process
from prefmorl_cli.preference.weight_learner import _Pairs
from prefmorl_cli.training.loop import Session, train

ROUNDS = 5


def trained_session(config: TrainConfig) -> tuple[Session, bench.JobWork]:
    """Train `config` under the bench's counters; the session as it was at the last checkpoint."""
    kept: dict[str, Session] = {}

    def keep(step: int, session: Session) -> None:
        kept["session"] = session

    with bench.counting_work() as work:
        train(config, checkpoint=keep)
    if "session" not in kept:
        raise SystemExit(f"{config.total_steps:,} env steps: too few for a checkpoint; give more")
    return kept["session"], work


def step_pairs(session: Session, rng: np.random.Generator, count: int) -> list[_Pairs]:
    """`count` updates' pairs, drawn and labelled by `WeightLearner.fit`'s own helper."""
    learner, trajectories = session.learner, session.trajectories.trajectories  # type: ignore[union-attr]
    assert learner is not None
    steps = learner.event_steps(trajectories)
    pairs = []
    while len(pairs) < count:
        drawn = learner._labelled_pairs(steps, None, rng)
        if drawn is not None:
            pairs.append(drawn[0])
    return pairs


def batches(members: int, size: int, rng: np.random.Generator, count: int) -> list[EnsembleBatch]:
    shape = (members, size)
    return [
        EnsembleBatch(
            obs=rng.random((*shape, OBS_DIM), dtype=np.float32),
            actions=rng.integers(0, N_ACTIONS, shape),
            rewards=rng.standard_normal(shape, dtype=np.float32),
            next_obs=rng.random((*shape, OBS_DIM), dtype=np.float32),
            terminated=rng.random(shape) < 0.01,
            truncated=np.zeros(shape, dtype=bool),
        )
        for _ in range(count)
    ]


def mean_seconds(call: Callable[[int], Any], calls: int) -> float:
    start = time.perf_counter()
    for i in range(calls):
        call(i)
    return (time.perf_counter() - start) / calls


def product_seconds(config: TrainConfig, **work: Any) -> float:
    return sum(p.seconds for p in bench.time_products(bench.job_products(config, bench.JobWork(**work))))


def main() -> None:
    training_process()
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 50_000
    config = TrainConfig(total_steps=steps, seed=0)
    # Checkpoints (the hook that hands over the session) come at multiples short of the last step.
    config = replace(config, checkpoint_every=max(min(config.checkpoint_every, steps // 2), 1))
    session, work = trained_session(config)
    learner = session.learner
    assert learner is not None and session.trajectories is not None
    if not work.w_steps or not work.q_updates:
        raise SystemExit(f"{steps:,} env steps made no W step or no Q update: give more env steps")
    q_rate = sum(work.q_updates.values()) / steps  # Q updates per env step of one seed
    w_rate = work.w_steps / steps
    rows = round(work.w_rows / work.w_steps)
    fit_rate = w_rate / learner.config.updates_per_round
    print(
        f"one default pmorl seed, {steps:,} env steps: {q_rate:.4f} Q updates and {w_rate:.4f} W steps "
        f"per env step, {rows:,} event rows per W step on average"
    )
    rng = np.random.default_rng(0)
    trajectories = session.trajectories.trajectories
    event_steps = learner.event_steps(trajectories)
    pairs = step_pairs(session, rng, 40)
    batch_size, per_round = config.dqn.batch_size, learner.config.updates_per_round
    ensembles = [
        (k, QEnsemble(OBS_DIM, N_ACTIONS, config.dqn, k), batches(k, batch_size, rng, 40)) for k in (5, 1)
    ]
    fit_rng = np.random.default_rng(1)
    for _ in range(ROUNDS):
        w_step = mean_seconds(lambda i: learner._torch_fit_step(event_steps, pairs[i % len(pairs)]), 200)
        fit = mean_seconds(lambda i: learner.fit(trajectories, fit_rng, event_steps), 10)
        w_products = product_seconds(config, w_steps=1, w_rows=rows)
        line = [
            f"W step {w_step * 1e6:,.0f} us (products {w_products / w_step:.0%}), "
            f"fit round {fit * 1e3:,.1f} ms (products {w_products * per_round / fit:.0%})"
        ]
        for k, ensemble, stack in ensembles:
            update = ensemble.update
            q_update = mean_seconds(lambda i, update=update, stack=stack: update(stack[i % len(stack)]), 200)
            q_products = product_seconds(config, q_updates={(k, batch_size): 1})
            # Per env step of one seed: a k-member update serves k seeds' env steps.
            learning = q_rate * q_update / k + fit_rate * fit
            products = q_rate * q_products / k + w_rate * w_products
            core = q_rate * q_update / k + w_rate * w_step
            line.append(
                f"{k} seed(s): Q update {q_update * 1e6:,.0f} us (products {q_products / q_update:.0%}); "
                f"Q updates + fit rounds {learning * 1e6:.1f} us per env step, "
                f"products {products / learning:.0%}; Q updates + W steps alone {products / core:.0%}"
            )
        print("\n  ".join(line))


if __name__ == "__main__":
    main()
