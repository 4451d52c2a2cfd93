"""The learned objective weights W(s, a) in [0, 1]^n and their fit on TPD-labelled trajectory pairs.

The DQN is trained on the scalarised reward sum_i w_i(s, a) r_i(s, a). W is fitted on pairs of whole
trajectories with the Bradley-Terry model (paper section 5):

* Equation 6. A trajectory's predicted return is R_hat(tau) = sum_t sum_i w_i(s_t, a_t) r_i(s_t, a_t),
  and the probability that tau_1 is preferred is
  P(tau_1 > tau_2) = exp R_hat(tau_1) / (exp R_hat(tau_1) + exp R_hat(tau_2)) = sigmoid(R_hat_1 - R_hat_2).
  Only steps where some objective fired contribute, which is why trajectories store just those steps.
* Equation 7. The loss is the binary cross-entropy between that probability and the TPD label of the
  pair (1 if tau_1 dominates, 0 if tau_2 does, optionally 0.5 for incomparable pairs).

`LearnerConfig` holds the ablations of these choices: what W sees (`weight_inputs`), and how pairs
are labelled (`comparison`: TPD or the primary return alone; `incomparable_label`).
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prefmorl_cli import tpd
from prefmorl_cli.config import LearnerConfig
from prefmorl_cli.trajectories import Trajectory

__all__ = ["WEIGHT_INPUTS", "WeightInputs", "WeightLearner", "WeightNetwork", "numpy_weights", "pearson"]


WeightInputs = Literal["state-action", "state", "constant"]
WEIGHT_INPUTS: tuple[str, ...] = typing.get_args(WeightInputs)


class WeightNetwork(nn.Module):
    """One sigmoid weight per (objective, action), from the observation, as `inputs` says.

    * "state-action" (the paper): an MLP with one head per (objective, action), W(s, a).
    * "state": the same MLP with one head per objective, W(s); every action shares it.
    * "constant": one free logit per objective and no input at all, a learned fixed weighting.

    Every variant answers with the same shapes, so the learner and the DQN never know which it is.
    `helper_max` scales the sigmoid of every objective but the first (the primary) to [0, helper_max].
    """

    def __init__(
        self,
        obs_dim: int,
        n_actions: int,
        n_objectives: int,
        hidden: Sequence[int],
        inputs: WeightInputs = "state-action",
        helper_max: float = 1.0,
    ) -> None:
        super().__init__()
        if inputs not in WEIGHT_INPUTS:
            raise ValueError(f"inputs must be one of {', '.join(WEIGHT_INPUTS)}, got {inputs!r}")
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

    def _objective_logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid weights of the action-blind variants, (B, n_objectives)."""
        if self.inputs == "constant":
            return self.constant.expand(obs.shape[0], -1)
        return self.head(self.body(obs))

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Pre-sigmoid weights, (B, n_objectives, n_actions)."""
        if self.inputs == "state-action":
            return self.head(self.body(obs)).view(-1, self.n_objectives, self.n_actions)
        return self._objective_logits(obs).unsqueeze(2).expand(-1, -1, self.n_actions)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """All weights, (B, n_objectives, n_actions), in [0, 1] (helpers: [0, helper_max])."""
        w = torch.sigmoid(self.logits(obs))
        return w if self.scale is None else w * torch.from_numpy(self.scale)[:, None]

    def select(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Weights of the taken actions, (B, n_objectives)."""
        if self.inputs != "state-action":
            w = torch.sigmoid(self._objective_logits(obs))
        else:
            index = actions.long().view(-1, 1, 1).expand(-1, self.n_objectives, 1)
            # Gathering before the sigmoid skips the heads of actions that were not taken.
            w = torch.sigmoid(self.logits(obs).gather(2, index).squeeze(2))
        return w if self.scale is None else w * torch.from_numpy(self.scale)


def numpy_weights(network: WeightNetwork, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """W of the taken actions (B, n_objectives), as `network.select` computes it, in NumPy."""
    if network.inputs == "constant":
        logits = np.broadcast_to(network.constant.detach().numpy(), (len(obs), network.n_objectives))
    else:
        h = np.asarray(obs, dtype=np.float32)
        for layer in network.body:
            if isinstance(layer, nn.Linear):
                h = h @ layer.weight.detach().numpy().T + layer.bias.detach().numpy()
            else:
                h = np.maximum(h, 0.0)
        logits = h @ network.head.weight.detach().numpy().T + network.head.bias.detach().numpy()
        if network.inputs == "state-action":
            logits = logits.reshape(len(obs), network.n_objectives, network.n_actions)
            logits = logits[np.arange(len(obs)), :, actions]
    w = (1.0 / (1.0 + np.exp(-logits))).astype(np.float32)
    return w if network.scale is None else w * network.scale


class _EventSteps:
    """The event steps of a list of trajectories, concatenated once so a fit never loops over them."""

    def __init__(self, trajectories: Sequence[Trajectory], obs_dim: int, n_objectives: int) -> None:
        lengths = np.array([len(t.actions) for t in trajectories], dtype=np.int64)
        self.lengths = lengths
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        # reshape keeps trajectories without events (k = 0) concatenable whatever their stored shape.
        self.obs = torch.as_tensor(
            np.concatenate([np.asarray(t.obs, np.float32).reshape(-1, obs_dim) for t in trajectories])
        )
        self.actions = torch.as_tensor(
            np.concatenate([np.asarray(t.actions, np.int64).reshape(-1) for t in trajectories])
        )
        self.objectives = torch.as_tensor(
            np.concatenate(
                [np.asarray(t.objectives, np.float32).reshape(-1, n_objectives) for t in trajectories]
            )
        )
        self.evaluations = np.stack([np.asarray(t.evaluation, np.float64) for t in trajectories])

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
            obs_dim, n_actions, n_objectives, config.hidden, config.weight_inputs, config.helper_weight_max
        )
        self.optimizer = torch.optim.Adam(
            self.network.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
        )

    # -- inference -------------------------------------------------------------------------------

    @torch.no_grad()
    def weights(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """W(s, a) of the taken actions, (B, n_objectives) float32."""
        obs_t = torch.as_tensor(np.asarray(obs, np.float32).reshape(-1, self.obs_dim))
        actions_t = torch.as_tensor(np.asarray(actions, np.int64).reshape(-1))
        return self.network.select(obs_t, actions_t).numpy()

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
        steps = _EventSteps(trajectories, self.obs_dim, self.n_objectives)
        with torch.no_grad():
            returns = self._segment_returns(steps, np.arange(len(trajectories)))
        return returns.numpy().astype(np.float64)

    def _segment_returns(self, steps: _EventSteps, members: np.ndarray) -> torch.Tensor:
        """R_hat of trajectories `members` from one forward pass over all their event steps."""
        rows, segment = steps.rows(members)
        returns = torch.zeros(len(members), dtype=torch.float32)
        if rows.size == 0:
            return returns
        rows_t = torch.as_tensor(rows)
        w = self.network.select(steps.obs[rows_t], steps.actions[rows_t])
        step_rewards = (w * steps.objectives[rows_t]).sum(dim=1)
        return returns.index_add(0, torch.as_tensor(segment), step_rewards)

    # -- fitting ---------------------------------------------------------------------------------

    def fit(self, trajectories: Sequence[Trajectory], rng: np.random.Generator) -> list[dict[str, Any]]:
        """Run `updates_per_round` Bradley-Terry steps on TPD pairs; one record per update with labels.

        Each record: "loss" (train BCE of the step), "holdout_accuracy" (share of the held-out pairs
        with a strict label whose predicted order matches it, NaN if there are none),
        "holdout_return_correlation" (Pearson correlation of R_hat, the scalarised return the DQN
        would see, with the true primary return over the distinct trajectories of the held-out
        pairs; see `pearson` for when it is NaN), "holdout_pairs" and "train_pairs" (pair counts).
        Held-out pairs are scored with the network as it was before the step, from the same forward
        pass, so they never influence the weights they are scored on.
        """
        n = len(trajectories)
        if n < 2:
            return []
        cfg = self.config
        # `cfg.comparison` changes only these labels, never the buffer's TPD ranking: the ablation asks
        # what the Pareto tie-break in the labels is worth to W, and keeping the same trajectories
        # (retention has its own switch) keeps that the one difference between the two runs.
        steps = _EventSteps(trajectories, self.obs_dim, self.n_objectives)
        n_pairs = min(cfg.pairs_per_update, n * (n - 1) // 2)
        records: list[dict[str, Any]] = []
        for _ in range(cfg.updates_per_round):
            a, b = _draw_pairs(n, n_pairs, rng)
            labels = tpd.label_pairs(steps.evaluations[a], steps.evaluations[b], self.primary, cfg.comparison)
            incomparable = np.isnan(labels)
            if cfg.incomparable_label is None:
                keep = ~incomparable
                a, b, labels = a[keep], b[keep], labels[keep]
            else:
                labels = np.where(incomparable, cfg.incomparable_label, labels)
            m = len(labels)
            if m == 0:
                continue
            # Pairs come out of `_draw_pairs` in random order, so the first ones are a random holdout;
            # at least one pair always trains.
            n_hold = min(int(math.floor(cfg.holdout_fraction * m)), m - 1)
            records.append(self._step(steps, a, b, labels, n_hold))
        return records

    def _step(
        self, steps: _EventSteps, a: np.ndarray, b: np.ndarray, labels: np.ndarray, n_hold: int
    ) -> dict[str, Any]:
        members, inverse = np.unique(np.concatenate([a, b]), return_inverse=True)
        pos_a, pos_b = inverse[: len(a)], inverse[len(a) :]
        returns = self._segment_returns(steps, members)
        diff = returns[torch.as_tensor(pos_a)] - returns[torch.as_tensor(pos_b)]
        smoothing = self.config.label_smoothing
        # Smoothed targets only train; the held-out accuracy below is scored on the labels themselves.
        train_labels = labels * (1.0 - 2.0 * smoothing) + smoothing if smoothing else labels
        target = torch.as_tensor(train_labels, dtype=torch.float32)

        # BCE on logits is BCE(sigmoid(R_a - R_b), label) without the overflow of exp(R_hat).
        loss = F.binary_cross_entropy_with_logits(diff[n_hold:], target[n_hold:])
        # Without a single event step among the pairs (possible only for ties kept at 0.5), R_hat is
        # a constant 0 and there is nothing to differentiate; the record still reports the loss.
        if loss.requires_grad:
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()

        held_diff = diff[:n_hold].detach().numpy()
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
        correlation = pearson(
            returns.detach().numpy()[held].astype(np.float64), steps.evaluations[members[held], self.primary]
        )
        return {
            "loss": float(loss.item()),
            "holdout_accuracy": accuracy,
            "holdout_return_correlation": correlation,
            "holdout_pairs": int(n_hold),
            "train_pairs": int(len(labels) - n_hold),
        }

    # -- persistence -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Network and optimiser state: tensors and plain containers only, for torch.load(weights_only)."""
        return {"network": self.network.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])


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
