"""The learned objective weights W(s, a) in [0, 1]^n and their fit on TPD-labelled trajectory pairs.

The DQN is trained on the scalarised reward sum_i w_i(s, a) r_i(s, a). W is fitted on pairs of whole
trajectories with the Bradley-Terry model (paper section 5):

* Equation 6. A trajectory's predicted return is R_hat(tau) = sum_t sum_i w_i(s_t, a_t) r_i(s_t, a_t),
  and the probability that tau_1 is preferred is
  P(tau_1 > tau_2) = exp R_hat(tau_1) / (exp R_hat(tau_1) + exp R_hat(tau_2)) = sigmoid(R_hat_1 - R_hat_2).
  Only steps where some objective fired contribute, which is why trajectories store just those steps.
* Equation 7. The loss is the binary cross-entropy between that probability and the TPD label of the
  pair (1 if tau_1 dominates, 0 if tau_2 does, optionally 0.5 for incomparable pairs).

`segment_length` > 0 replaces whole trajectories by windows: two trajectories cut to the same L steps
from the same random step t, R_hat summed over the window, and the TPD label taken on their returns
from t to the end. A window's own events then no longer decide the label; what they lead to does, so
W has to weight an event by what it is worth later, and a recharge that keeps the UAV flying is worth
the deliveries it makes possible (a horizon the DQN's discount does not see at gamma 0.9).

`LearnerConfig` holds the ablations of these choices: what W sees (`weight_inputs`), and how pairs
are labelled (`comparison`: TPD or the primary return alone; `incomparable_label`).
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prefmorl_cli.config import LearnerConfig
from prefmorl_cli.preference import tpd
from prefmorl_cli.preference.flat_adam import FlatAdam
from prefmorl_cli.preference.trajectory_buffer import Trajectory, event_times
from prefmorl_cli.preference.weight_numpy import (  # the fit and forward pass in NumPy (`backend="numpy"`)
    CLIP_MARGIN,
    NumpyForward,
    numpy_adam,
    numpy_head_weights,
    numpy_heads,
    numpy_weights,
)

__all__ = [
    "WEIGHT_INPUTS",
    "WeightInputs",
    "WeightLearner",
    "WeightNetwork",
    "numpy_head_weights",
    "numpy_heads",
    "numpy_weights",
    "pearson",
]


WeightInputs = Literal["state-action", "state", "constant"]
WEIGHT_INPUTS: tuple[str, ...] = typing.get_args(WeightInputs)
WeightOutput = Literal["sigmoid", "clipped"]
WEIGHT_OUTPUTS: tuple[str, ...] = typing.get_args(WeightOutput)


class WeightNetwork(nn.Module):
    """One sigmoid weight per (objective, action), from the observation, as `inputs` says.

    * "state-action" (the paper): an MLP with one head per (objective, action), W(s, a).
    * "state": the same MLP with one head per objective, W(s); every action shares it.
    * "constant": one free logit per objective and no input at all, a learned fixed weighting.

    Every variant answers with the same shapes, so the learner and the DQN never know which it is.
    `helper_max` scales the sigmoid of every objective but the first (the primary) to [0, helper_max].
    `output` "clipped" replaces the sigmoid s by (1 + 2 m) s - m clipped to [0, 1] (`CLIP_MARGIN`),
    whose gradient is the unclipped line's everywhere (straight through the clip), so a weight
    that reached 0 still learns.
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_objectives: int,
        hidden: Sequence[int],
        inputs: WeightInputs = "state-action",
        helper_max: float = 1.0,
        output: WeightOutput = "sigmoid",
    ) -> None:
        super().__init__()
        if inputs not in WEIGHT_INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(WEIGHT_INPUTS)}, got {inputs!r}")
        if output not in WEIGHT_OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(WEIGHT_OUTPUTS)}, got {output!r}")
        self.output: WeightOutput = output
        # A plain attribute, not a buffer: it comes from the config, and checkpoints keep their keys.
        self.scale = (
            None if helper_max == 1.0 else np.array([1.0] + [helper_max] * (n_objectives - 1), np.float32)
        )
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.n_objectives = n_objectives
        self.inputs: WeightInputs = inputs
        if inputs == "constant":
            # Zero logits: every weight starts at 0.5, as the networks' zeroed heads do.
            self.constant = nn.Parameter(torch.zeros(n_objectives))
            return
        layers: list[nn.Module] = []
        width = obs_dim
        for size in hidden:
            layers += [nn.Linear(width, size), nn.ReLU()]
            width = size
        self.body = nn.Sequential(*layers)
        self.head = nn.Linear(width, n_objectives * (n_actions if inputs == "state-action" else 1))
        # Zero logits make every weight 0.5: no objective is favoured before any preference is seen,
        # and the hidden layers keep their random init so the gradient can still shape them.
        nn.init.zeros_(self.head.weight)
        nn.init.zeros_(self.head.bias)

    def _heads(self, obs: torch.Tensor) -> torch.Tensor:
        """The MLP's head outputs: `head(body(obs))`, op for op, without the module calls.

        Every W step runs this under autograd; calling the body's and the head's modules (their
        hook checks and dispatch) took ~15% of that forward pass for the same aten operations.
        Forward hooks on the submodules are therefore not run.
        """
        h = obs
        for module in self.body:
            if isinstance(module, nn.Linear):
                h = F.linear(h, module.weight, module.bias)
            elif isinstance(module, nn.ReLU) and not module.inplace:
                h = torch.relu(h)  # what nn.ReLU's forward calls
            else:
                h = module(h)
        return F.linear(h, self.head.weight, self.head.bias)

    def _objective_logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid weights of the action-blind variants, (B, n_objectives)."""
        if self.inputs == "constant":
            return self.constant.expand(obs.shape[0], -1)
        return self._heads(obs)

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid weights, (B, n_objectives, n_actions)."""
        if self.inputs == "state-action":
            return self._heads(obs).view(-1, self.n_objectives, self.n_actions)
        return self._objective_logits(obs).unsqueeze(2).expand(-1, -1, self.n_actions)

    def _squash(self, logits: torch.Tensor) -> torch.Tensor:
        """The weight in [0, 1] of each logit: its sigmoid, or the clipped output (class docstring)."""
        w = torch.sigmoid(logits)
        if self.output == "sigmoid":
            return w
        line = w * (1.0 + 2.0 * CLIP_MARGIN) - CLIP_MARGIN
        # The clip's value with the line's gradient: at 0 the fit can still push a weight back up.
        return line + (line.clamp(0.0, 1.0) - line).detach()

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """All weights, (B, n_objectives, n_actions), in [0, 1] (helpers: [0, helper_max])."""
        w = self._squash(self.logits(obs))
        return w if self.scale is None else w * torch.from_numpy(self.scale)[:, None]

    def select(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Weights of the taken actions, (B, n_objectives)."""
        if self.inputs != "state-action":
            w = self._squash(self._objective_logits(obs))
        else:
            index = actions.long().view(-1, 1, 1).expand(-1, self.n_objectives, 1)
            # Gathering before the sigmoid skips the heads of actions that were not taken.
            w = self._squash(self.logits(obs).gather(2, index).squeeze(2))
        return w if self.scale is None else w * torch.from_numpy(self.scale)


@dataclass(frozen=True)
class _Pairs:
    """One Bradley-Terry step's pairs over `count` scored items (whole trajectories or windows of
    them): the event rows of each item and the item (`segment`) each row belongs to, each item's
    true return vector, each pair's items, the training targets, and how many leading pairs are
    held out (scored, never trained on)."""

    rows: np.ndarray
    segment: np.ndarray
    count: int
    evaluations: np.ndarray
    pos_a: np.ndarray
    pos_b: np.ndarray
    target: np.ndarray
    n_hold: int


class EventSteps:
    """The event steps of a list of trajectories, concatenated once so a fit never loops over them."""

    def __init__(
        self, trajectories: Sequence[Trajectory], obs_dim: int, n_objectives: int, times: bool = False
    ) -> None:
        lengths = np.array([len(t.actions) for t in trajectories], dtype=np.int64)
        self.lengths = lengths
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        # reshape keeps trajectories without events (k = 0) concatenable whatever their stored shape.
        self.obs = np.concatenate([np.asarray(t.obs, np.float32).reshape(-1, obs_dim) for t in trajectories])
        self.actions = np.concatenate([np.asarray(t.actions, np.int64).reshape(-1) for t in trajectories])
        self.objectives = np.concatenate(
            [np.asarray(t.objectives, np.float32).reshape(-1, n_objectives) for t in trajectories]
        )
        self.evaluations = np.stack([np.asarray(t.evaluation, np.float64) for t in trajectories])
        # Only window pairs read the event times; None when not asked for or not known for every one.
        self.times = event_times(trajectories) if times else None

    def tensors(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """obs, actions and objectives as torch tensors sharing the arrays' memory."""
        return torch.from_numpy(self.obs), torch.from_numpy(self.actions), torch.from_numpy(self.objectives)

    def rows(self, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Step rows of the trajectories `members` and the position in `members` each row belongs to."""
        lengths = self.lengths[members]
        segment = np.repeat(np.arange(len(members)), lengths)
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        rows = self.starts[members][segment] + (np.arange(int(lengths.sum())) - offsets[segment])
        return rows, segment


class WeightLearner:
    """Owns W(s, a), scalarises rewards with it and fits it on TPD pairs of trajectories."""

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_objectives: int,
        config: LearnerConfig,
        primary: int = 0,
    ) -> None:
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.n_objectives = n_objectives
        self.config = config
        self.primary = primary
        self.network = WeightNetwork(
            obs_dim,
            n_actions,
            n_objectives,
            config.hidden,
            config.weight_inputs,
            config.helper_weight_max,
            config.weight_output,
        )
        # The multi-tensor form does the single-tensor form's arithmetic, op for op, in fewer calls;
        # the torch fit steps it on flat buffers (FlatAdam), fewer calls still.
        self.optimizer = torch.optim.Adam(
            self.network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay, foreach=True
        )
        self._flat_adam = FlatAdam(self.optimizer)

    # -- inference -------------------------------------------------------------------------------

    @torch.no_grad()
    def weights(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """W(s, a) of the taken actions, (B, n_objectives) float32."""
        obs = np.asarray(obs, np.float32).reshape(-1, self.obs_dim)
        actions = np.asarray(actions, np.int64).reshape(-1)
        if self.config.backend == "numpy":
            return numpy_weights(self.network, obs, actions)
        return self.network.select(torch.as_tensor(obs), torch.as_tensor(actions)).numpy()

    def reward(self, obs: np.ndarray, actions: np.ndarray, objectives: np.ndarray) -> np.ndarray:
        """Scalarised reward sum_i w_i(s, a) r_i(s, a), (B,) float32."""
        objectives = np.asarray(objectives, np.float32)
        out = np.zeros(len(objectives), dtype=np.float32)
        # Most replay rows carry no event and their reward is 0 whatever W says, so the network only
        # sees the rows that fired; a batch without events costs no forward pass at all.
        fired = np.flatnonzero(np.any(objectives != 0.0, axis=1))
        if fired.size == 0:
            return out
        w = self.weights(np.asarray(obs)[fired], np.asarray(actions)[fired])
        out[fired] = np.sum(w * objectives[fired], axis=1)
        return out

    def predicted_returns(self, trajectories: Sequence[Trajectory]) -> np.ndarray:
        """R_hat of each trajectory under the current W, (len(trajectories),) float64."""
        if len(trajectories) == 0:
            return np.zeros(0, dtype=np.float64)
        steps = EventSteps(trajectories, self.obs_dim, self.n_objectives)
        rows, segment = steps.rows(np.arange(len(trajectories)))
        if self.config.backend == "numpy":
            returns = self._numpy_returns(steps, rows, segment, len(trajectories))[0]
        else:
            with torch.no_grad():
                returns = self._segment_returns(steps, rows, segment, len(trajectories)).numpy()
        return returns.astype(np.float64)

    def _segment_returns(
        self, steps: EventSteps, rows: np.ndarray, segment: np.ndarray, count: int
    ) -> torch.Tensor:
        """R_hat of `count` items, item `segment[j]` summing event row `rows[j]`, in one forward pass."""
        returns = torch.zeros(count, dtype=torch.float32)
        if rows.size == 0:
            return returns
        obs, actions, objectives = steps.tensors()
        rows_t = torch.as_tensor(rows)
        w = self.network.select(obs[rows_t], actions[rows_t])
        step_rewards = (w * objectives[rows_t]).sum(dim=1)
        return returns.index_add(0, torch.as_tensor(segment), step_rewards)

    def _numpy_returns(
        self, steps: EventSteps, rows: np.ndarray, segment: np.ndarray, count: int
    ) -> tuple[np.ndarray, NumpyForward | None]:
        """R_hat (float32) of `count` items as `_segment_returns`, with the forward pass behind it."""
        if rows.size == 0:
            return np.zeros(count, dtype=np.float32), None
        forward = NumpyForward(self.network, steps.obs[rows], steps.actions[rows])
        step_rewards = (forward.weights * steps.objectives[rows]).sum(axis=1, dtype=np.float32)
        returns = np.bincount(segment, step_rewards, minlength=count).astype(np.float32)
        return returns, forward

    # -- fitting ---------------------------------------------------------------------------------

    def event_steps(self, trajectories: Sequence[Trajectory]) -> EventSteps:
        """The event steps of `trajectories` concatenated as `fit` reads them (with their event times
        when window pairs need them), to hand to `fit` and to whatever else reads the same steps."""
        return EventSteps(trajectories, self.obs_dim, self.n_objectives, times=self.config.segment_length > 0)

    def fit(
        self, trajectories: Sequence[Trajectory], rng: np.random.Generator, steps: EventSteps | None = None
    ) -> list[dict[str, Any]]:
        """Run `updates_per_round` Bradley-Terry steps on TPD pairs; one record per update with labels.

        `steps` is `event_steps(trajectories)` when the caller has it already (built here otherwise).

        Each record: "loss" (train BCE of the step), "holdout_accuracy" (share of the held-out pairs
        with a strict label whose predicted order matches it, NaN if there are none),
        "holdout_return_correlation" (Pearson correlation of R_hat, the scalarised return the DQN
        would see, with the true primary return over the distinct trajectories of the held-out
        pairs; see `pearson` for when it is NaN), "holdout_pairs" and "train_pairs" (pair counts).
        Held-out pairs are scored with the network as it was before the step, from the same forward
        pass, so they never influence the weights they are scored on.
        """
        if len(trajectories) < 2:
            return []
        cfg = self.config
        if steps is None:
            steps = self.event_steps(trajectories)
        horizon = None
        if cfg.segment_length > 0:
            if steps.times is None:
                raise ValueError("window pairs need the event times of every trajectory")
            # Windows start anywhere an event could still happen, so late-episode decisions are scored too.
            horizon = int(steps.times.max()) + 1 if steps.times.size else 1
        records: list[dict[str, Any]] = []
        for _ in range(cfg.updates_per_round):
            drawn = self._labelled_pairs(steps, horizon, rng)
            if drawn is not None:
                records.append(self._step(steps, *drawn))
        return records

    def _labelled_pairs(
        self, steps: EventSteps, horizon: int | None, rng: np.random.Generator
    ) -> tuple[_Pairs, np.ndarray] | None:
        """One update's pairs of the trajectories of `steps`, drawn and TPD-labelled, with their
        labels (window pairs starting before `horizon` when it is given); None if none is kept."""
        cfg = self.config
        n = len(steps.lengths)
        a, b = _draw_pairs(n, min(cfg.pairs_per_update, n * (n - 1) // 2), rng)
        starts = rng.integers(0, horizon, size=len(a)) if horizon is not None else None
        ea, eb = self._compared(steps, a, b, starts)
        # `cfg.comparison` changes only these labels, never the buffer's TPD ranking: the ablation asks
        # what the Pareto tie-break in the labels is worth to W, and keeping the same trajectories
        # (retention has its own switch) keeps that the one difference between the two runs.
        labels = tpd.label_pairs(ea, eb, self.primary, cfg.comparison, cfg.tie_break)
        incomparable = np.isnan(labels)
        if cfg.incomparable_label is None:
            keep = ~incomparable
            a, b, labels = a[keep], b[keep], labels[keep]
            starts = None if starts is None else starts[keep]
        else:
            labels = np.where(incomparable, cfg.incomparable_label, labels)
        m = len(labels)
        if m == 0:
            return None
        # Pairs come out of `_draw_pairs` in random order, so the first ones are a random holdout;
        # at least one pair always trains.
        n_hold = min(int(math.floor(cfg.holdout_fraction * m)), m - 1)
        return self._pairs(steps, a, b, starts, labels, n_hold), labels

    def _compared(
        self, steps: EventSteps, a: np.ndarray, b: np.ndarray, starts: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The return vectors TPD labels each pair by: whole episodes, or from each window's start on."""
        if starts is None:
            return steps.evaluations[a], steps.evaluations[b]
        evaluations = _windows(steps, np.concatenate([a, b]), np.concatenate([starts, starts]), 0)[2]
        return evaluations[: len(a)], evaluations[len(a) :]

    def _pairs(
        self,
        steps: EventSteps,
        a: np.ndarray,
        b: np.ndarray,
        starts: np.ndarray | None,
        labels: np.ndarray,
        n_hold: int,
    ) -> _Pairs:
        smoothing = self.config.label_smoothing
        # Smoothed targets only train; the held-out accuracy is scored on the labels themselves.
        train_labels = labels * (1.0 - 2.0 * smoothing) + smoothing if smoothing else labels
        target = np.asarray(train_labels, dtype=np.float32)
        if starts is None:
            members, inverse = np.unique(np.concatenate([a, b]), return_inverse=True)
            rows, segment = steps.rows(members)
            count, evaluations = len(members), steps.evaluations[members]
            pos_a, pos_b = inverse[: len(a)], inverse[len(a) :]
        else:
            m = len(a)
            rows, segment, evaluations = _windows(
                steps, np.concatenate([a, b]), np.concatenate([starts, starts]), self.config.segment_length
            )
            count, pos_a, pos_b = 2 * m, np.arange(m), np.arange(m, 2 * m)
        return _Pairs(rows, segment, count, evaluations, pos_a, pos_b, target, n_hold)

    def _step(self, steps: EventSteps, pairs: _Pairs, labels: np.ndarray) -> dict[str, Any]:
        fit_step = self._numpy_fit_step if self.config.backend == "numpy" else self._torch_fit_step
        # R_hat of every item before the step: held-out pairs are scored on them.
        returns, loss = fit_step(steps, pairs)
        pos_a, pos_b, n_hold = pairs.pos_a, pairs.pos_b, pairs.n_hold
        diff = returns[pos_a] - returns[pos_b]

        held_diff = diff[:n_hold]
        held_labels = labels[:n_hold]
        strict = held_labels != 0.5
        if strict.any():
            # A zero difference predicts no order and so matches neither strict label.
            predicted = np.sign(held_diff[strict])
            wanted = np.where(held_labels[strict] == 1.0, 1.0, -1.0)
            accuracy = float(np.mean(predicted == wanted))
        else:
            accuracy = float("nan")
        held = np.unique(np.concatenate([pos_a[:n_hold], pos_b[:n_hold]]))
        true_returns = pairs.evaluations[held, self.primary]
        correlation = pearson(returns[held].astype(np.float64), true_returns)
        return {
            "loss": loss,
            "holdout_accuracy": accuracy,
            "holdout_return_correlation": correlation,
            "holdout_pairs": int(n_hold),
            "train_pairs": int(len(labels) - n_hold),
        }

    def _torch_fit_step(self, steps: EventSteps, pairs: _Pairs) -> tuple[np.ndarray, float]:
        """One Bradley-Terry step by autograd; R_hat of the items before it and the training loss."""
        returns = self._segment_returns(steps, pairs.rows, pairs.segment, pairs.count)
        diff = returns[torch.as_tensor(pairs.pos_a)] - returns[torch.as_tensor(pairs.pos_b)]
        # BCE on logits is BCE(sigmoid(R_a - R_b), label) without the overflow of exp(R_hat).
        trained, scale = diff[pairs.n_hold :], self.config.return_scale
        logits = trained if scale == 1.0 else trained * scale
        loss = F.binary_cross_entropy_with_logits(logits, torch.from_numpy(pairs.target[pairs.n_hold :]))
        # Without a single event step among the pairs (ties kept at 0.5, or windows without events),
        # R_hat is a constant 0 and there is nothing to differentiate; the record still reports the loss.
        if loss.requires_grad:
            # What zero_grad(set_to_none=True) does, without its per-step bookkeeping.
            for group in self.optimizer.param_groups:
                for param in group["params"]:
                    param.grad = None
            loss.backward()
            if self._flat_adam.optimizer is self.optimizer:
                self._flat_adam.step()
            else:  # an optimiser swapped in from outside steps itself
                self.optimizer.step()
        return returns.detach().numpy(), float(loss.item())

    def _numpy_fit_step(self, steps: EventSteps, pairs: _Pairs) -> tuple[np.ndarray, float]:
        """The same step as `_torch_fit_step` with a hand-written backward pass and Adam in NumPy."""
        rows, segment, m = pairs.rows, pairs.segment, pairs.count
        returns, forward = self._numpy_returns(steps, rows, segment, m)
        train_a, train_b = pairs.pos_a[pairs.n_hold :], pairs.pos_b[pairs.n_hold :]
        y, scale = pairs.target[pairs.n_hold :], np.float32(self.config.return_scale)
        logits = (returns[train_a] - returns[train_b]) * scale
        loss = float(np.mean(np.logaddexp(np.float32(0.0), logits) - y * logits))
        if forward is None:  # no event step: R_hat is a constant 0, as in the torch step
            return returns, loss
        with np.errstate(over="ignore"):
            d_diff = (1.0 / (1.0 + np.exp(-logits)) - y) * (scale / np.float32(len(logits)))
        d_returns = np.bincount(train_a, d_diff, minlength=m) - np.bincount(train_b, d_diff, minlength=m)
        d_weights = d_returns.astype(np.float32)[segment][:, None] * steps.objectives[rows]
        numpy_adam(self.optimizer, forward.gradients(d_weights))
        return returns, loss

    # -- persistence -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Network and optimiser state: tensors and plain containers only, for torch.load(weights_only)."""
        return {"network": self.network.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])
        self._flat_adam.adopt_state()
        # Checkpoints written before the multi-tensor form was chosen say foreach=None.
        for group in self.optimizer.param_groups:
            group["foreach"] = True


def pearson(x: np.ndarray, y: np.ndarray) -> float:
    """Pearson correlation of two equal-length samples; NaN below 3 points or when either is constant.

    Two points always correlate perfectly, so they say nothing about how well W ranks returns.
    """
    if len(x) < 3:
        return float("nan")
    dx, dy = x - x.mean(), y - y.mean()
    scale = math.sqrt(float(dx @ dx) * float(dy @ dy))
    if scale == 0.0:
        return float("nan")
    # Rounding can carry a perfect correlation a hair past 1, which no reader of the metric expects.
    return float(np.clip(float(dx @ dy) / scale, -1.0, 1.0))


def _windows(
    steps: EventSteps, trajectories: np.ndarray, starts: np.ndarray, length: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Window j of trajectory `trajectories[j]` from step `starts[j]`: its event rows (`length` steps
    from the start; 0 = none), the window each row belongs to, and each window's return vector from
    its start to the episode's end (float64, what TPD labels it by)."""
    rows, segment = steps.rows(trajectories)
    times = steps.times[rows]  # type: ignore[index]
    begin = starts[segment]
    later = times >= begin
    evaluations = np.zeros((len(trajectories), steps.objectives.shape[1]), dtype=np.float64)
    np.add.at(evaluations, segment[later], steps.objectives[rows[later]].astype(np.float64))
    inside = later & (times < begin + length)
    return rows[inside], segment[inside], evaluations


def _draw_pairs(n: int, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """`count` distinct unordered pairs (a, b), a != b, of range(n), in random order.

    Sampling pair numbers without replacement keeps one update from spending its budget on the same
    pair twice. Orientation is irrelevant: the BCE of (b, a, 1 - y) equals that of (a, b, y).
    """
    k = rng.choice(n * (n - 1) // 2, size=count, replace=False)
    # Pair number k <-> (i, j) with i < j and k = j (j - 1) / 2 + i; the float root can be off by one.
    j = np.floor((1.0 + np.sqrt(1.0 + 8.0 * k)) / 2.0).astype(np.int64)
    j = np.where(j * (j - 1) // 2 > k, j - 1, j)
    j = np.where((j + 1) * j // 2 <= k, j + 1, j)
    i = k - j * (j - 1) // 2
    return j, i
