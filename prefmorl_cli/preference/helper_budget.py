"""Helper budgets: in an episode, a helper's reward is paid only up to what the best trajectory needed.

Among the stored trajectories, those with the best primary return show how much of each helper that
return was reached with; the least of them is the helper's budget. A helper reward beyond it in an
episode is reward the primary did not need (a door opened again, a station farmed), and is paid 0,
to the Q-learner and in W's fit alike: a helper that can be collected again and again cannot pay
more than once what the best episode collected. Only the positive part of a helper's reward counts
against its budget and is capped; costs (negative rewards) are always paid. While no trajectory
beats the worst primary return, nothing is known to be unneeded and every budget is unlimited.

The learner reads how much of each helper its episode has collected so far from its observation
(`HelperReturnsObservation`, squashed by x / (1 + |x|), inverted here), so the capped reward is a
function of what it sees.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from prefmorl_cli.preference.trajectory_buffer import Trajectory

#: A reward function of a replay batch: (obs, actions, objectives) -> (B,) rewards.
RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def helper_budget(trajectories: Sequence[Trajectory], primary: int = 0) -> np.ndarray:
    """(n - 1,) float64: each helper's budget (the objectives other than `primary`, in order), the
    least positive-part return of that helper among the trajectories of the best primary return;
    inf everywhere while fewer than two trajectories are stored or none beats the worst."""
    if not trajectories:
        raise ValueError("a budget needs at least one trajectory")
    n = trajectories[0].evaluation.shape[0]
    helpers = [i for i in range(n) if i != primary]
    unlimited = np.full(len(helpers), np.inf)
    if len(trajectories) < 2:
        return unlimited
    primaries = np.array([t.evaluation[primary] for t in trajectories])
    best = primaries.max()
    if best <= primaries.min():
        return unlimited
    collected = np.array(
        [np.maximum(t.objectives[:, helpers].astype(np.float64), 0.0).sum(axis=0) for t in trajectories]
    )
    return collected[primaries == best].min(axis=0)


def paid(before: np.ndarray, rewards: np.ndarray, budget: np.ndarray) -> np.ndarray:
    """(B, k) float32: helper rewards `rewards` (B, k) as paid when the episode had collected `before`
    (B, k) of each helper: the positive part only up to what is left of `budget` (k,), costs whole."""
    rewards = np.asarray(rewards, dtype=np.float64)
    positive = np.maximum(rewards, 0.0)
    left = np.maximum(budget - np.asarray(before, dtype=np.float64), 0.0)
    return (np.minimum(positive, left) + np.minimum(rewards, 0.0)).astype(np.float32)


def budgeted_trajectory(trajectory: Trajectory, budget: np.ndarray, primary: int = 0) -> Trajectory:
    """`trajectory` with each helper's rewards as `paid` under `budget` (its returns summed again)."""
    objectives = trajectory.objectives.astype(np.float64)
    helpers = [i for i in range(objectives.shape[1]) if i != primary]
    positive = np.maximum(objectives[:, helpers], 0.0)
    # What the episode had collected before each event step: the events before it (a step without an
    # event adds nothing).
    before = np.cumsum(positive, axis=0) - positive
    out = objectives.astype(np.float32)
    out[:, helpers] = paid(before, objectives[:, helpers], budget)
    evaluation = trajectory.evaluation.copy()
    evaluation[helpers] = out[:, helpers].astype(np.float64).sum(axis=0)
    return Trajectory(
        evaluation=evaluation,
        obs=trajectory.obs,
        actions=trajectory.actions,
        objectives=out,
        times=trajectory.times,
    )


def collected_so_far(obs: np.ndarray, helpers: int) -> np.ndarray:
    """(B, helpers) float64: the helper reward the episode had collected before each observation,
    from its last `helpers` columns (x / (1 + x) of it, x >= 0)."""
    squashed = np.asarray(obs[:, obs.shape[1] - helpers :], dtype=np.float64)
    return squashed / np.maximum(1.0 - squashed, np.finfo(np.float64).tiny)


class BudgetedReward:
    """A reward function (`obs, actions, objectives -> (B,)`) that pays the helpers under a budget.

    `budget()` gives the current budget (k,); the objectives are the learner's (primary first, then
    the k helpers), and the observations end with the squashed helper returns so far.
    """

    def __init__(self, inner: RewardFn, budget: Callable[[], np.ndarray]) -> None:
        self.inner = inner
        self.budget = budget

    def __call__(self, obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray) -> np.ndarray:
        budget = self.budget()
        if np.all(np.isinf(budget)):
            return self.inner(obs, actions, objectives)
        k = budget.shape[0]
        capped = np.array(objectives, dtype=np.float32)
        capped[:, 1:] = paid(collected_so_far(obs, k), capped[:, 1:], budget)
        return self.inner(obs, actions, capped)
