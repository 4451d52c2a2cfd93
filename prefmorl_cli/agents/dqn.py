"""Deep Q-learning on a scalar reward supplied per gradient step.

The learner never sees the objective vector: the training loop scalarises each sampled
batch (with the learned weights W(s, a) or fixed weights) and hands the result to
`DQN.update`, so one DQN serves every method.

Acting runs every env step on a handful of observations, where torch's per-call overhead
dominates the arithmetic; the greedy forward pass is therefore a NumPy matmul chain on
views of the online network's parameters, which skips torch's dispatch for each layer
(the timing is in docs/performance.md).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from prefmorl_cli.agents.replay_buffer import ReplayBatch
from prefmorl_cli.config import DQNConfig


class QNetwork(nn.Module):
    """MLP from an observation to one Q-value per action, ReLU between layers."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: tuple[int, ...]) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, n_actions))
        self.net = nn.Sequential(*layers)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def linears(self) -> list[nn.Linear]:
        """The affine layers in order; a ReLU follows every one but the last."""
        return [m for m in self.net if isinstance(m, nn.Linear)]


def linear_epsilon(step: int, total_steps: int, config: DQNConfig) -> float:
    """Epsilon decayed linearly over the first `exploration_fraction` of the run, then flat."""
    decay_steps = config.exploration_fraction * total_steps
    if decay_steps <= 0:
        return config.epsilon_end
    progress = min(max(step, 0) / decay_steps, 1.0)
    return config.epsilon_start + progress * (config.epsilon_end - config.epsilon_start)


def _make_adam(params: list[nn.Parameter], lr: float) -> tuple[torch.optim.Adam, bool]:
    """Fused Adam when this torch build supports it on CPU (Adam's elementwise steps in fewer calls)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True), True
    except (RuntimeError, ValueError, TypeError):
        return torch.optim.Adam(params, lr=lr), False


class DQN:
    """Online and target Q-networks, Adam, and the gradient-step counter."""

    def __init__(self, obs_dim: int, n_actions: int, config: DQNConfig) -> None:
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config
        self.online = QNetwork(obs_dim, n_actions, config.hidden)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.optimizer, self.fused = _make_adam(list(self.online.parameters()), config.learning_rate)
        self.steps = 0
        """Gradient steps taken."""
        self._last_td: np.ndarray | None = None
        self._np_layers: list[tuple[np.ndarray, np.ndarray]] = []
        self._refresh_numpy_weights()

    def _refresh_numpy_weights(self) -> None:
        # Views that share memory with the parameters: the optimiser and `load_state_dict`
        # write in place, so acting always sees the current online weights at no cost per
        # update (copying them would cost more per update than the forward pass saves).
        # Re-taken after a load in case a parameter's storage was ever replaced.
        self._np_layers = [
            (layer.weight.detach().numpy().T, layer.bias.detach().numpy()) for layer in self.online.linears()
        ]

    def q_values_numpy(self, obs: np.ndarray) -> np.ndarray:
        """Online Q-values (B, n_actions) computed in NumPy."""
        h = np.asarray(obs, dtype=np.float32)
        last = len(self._np_layers) - 1
        for i, (weight_t, bias) in enumerate(self._np_layers):
            h = h @ weight_t + bias
            if i < last:
                np.maximum(h, 0.0, out=h)
        return h

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions (B,) int64 for observations (B, obs_dim); ties go to the first action."""
        return self.q_values_numpy(obs).argmax(axis=1)

    def act(self, obs: np.ndarray, epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions (B,) int64, every row exploring independently."""
        # One uniform draw serves both the explore coin and the random action: a single
        # generator call is several times cheaper than `random` plus `integers`, and
        # floor(u * n_actions) is uniform up to a bias of n_actions / 2**53. Drawing the
        # same amount on every call keeps the stream independent of epsilon and of which
        # rows explored.
        u = rng.random((2, len(obs)))
        explore = u[0] < epsilon
        random_actions = (u[1] * self.n_actions).astype(np.int64)
        if explore.all():
            return random_actions
        return np.where(explore, random_actions, self.greedy(obs))

    def _dones(self, batch: ReplayBatch) -> np.ndarray:
        if self.config.bootstrap_on_truncation:
            return batch.terminated
        # The clock is in the observation: the time limit is the true end of the task.
        return batch.terminated | batch.truncated

    @torch.no_grad()
    def td_targets(
        self, batch: ReplayBatch, rewards: np.ndarray, discounts: np.ndarray | None = None
    ) -> torch.Tensor:
        """y = r + gamma * (1 - done) * Q_target(s', a'), a' from the online net under Double DQN.

        `discounts` (B,) replaces gamma per transition: gamma ** m for an m-step return in `rewards`.
        """
        next_obs = torch.from_numpy(np.asarray(batch.next_obs, dtype=np.float32))
        next_q_target = self.target(next_obs)
        if self.config.double_dqn:
            next_actions = self.online(next_obs).argmax(dim=1, keepdim=True)
            next_q = next_q_target.gather(1, next_actions).squeeze(1)
        else:
            next_q = next_q_target.max(dim=1).values
        r = torch.from_numpy(np.asarray(rewards, dtype=np.float32))
        not_done = torch.from_numpy(~np.asarray(self._dones(batch), dtype=bool)).to(torch.float32)
        if discounts is not None:
            return r + torch.from_numpy(np.asarray(discounts, dtype=np.float32)) * not_done * next_q
        return r + self.config.gamma * not_done * next_q

    def update(
        self,
        batch: ReplayBatch,
        rewards: np.ndarray,
        *,
        discounts: np.ndarray | None = None,
        weights: np.ndarray | None = None,
    ) -> dict[str, float]:
        """One gradient step on the Huber TD loss; returns the loss and the mean Q(s, a).

        `weights` (B,) are importance weights of a prioritised batch: the loss is then the mean of
        weights * elementwise Huber. The step's TD errors are available afterwards from `last_td`.
        """
        for name, values in (("rewards", rewards), ("discounts", discounts), ("weights", weights)):
            if values is not None and np.shape(values) != (len(batch),):
                # A (B, 1) reward would broadcast against (B,) Q-values into a (B, B) loss.
                raise ValueError(f"{name} must have shape ({len(batch)},), got {np.shape(values)}")
        targets = self.td_targets(batch, rewards, discounts)
        obs = torch.from_numpy(np.asarray(batch.obs, dtype=np.float32))
        actions = torch.from_numpy(np.asarray(batch.actions, dtype=np.int64)).unsqueeze(1)
        q = self.online(obs).gather(1, actions).squeeze(1)
        if weights is None:
            loss = F.smooth_l1_loss(q, targets)
        else:
            w = torch.from_numpy(np.asarray(weights, dtype=np.float32))
            loss = (w * F.smooth_l1_loss(q, targets, reduction="none")).mean()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(self.online.parameters(), self.config.max_grad_norm)
        self.optimizer.step()
        self.steps += 1
        if self.steps % self.config.target_update_interval == 0:
            self._update_target()
        q = q.detach()
        self._last_td = (q - targets).numpy()
        return {"loss": loss.item(), "q_mean": q.mean().item()}

    def last_td(self) -> np.ndarray:
        """TD errors Q(s, a) - y (B,) float32 of the last update's batch, before the step (a copy).

        What prioritised replay sets the sampled transitions' priorities from. A method rather than
        a key of `update`'s result, so that the result stays a dict of floats.
        """
        if self._last_td is None:
            raise ValueError("no update has been taken yet")
        return self._last_td.copy()

    @torch.no_grad()
    def _update_target(self) -> None:
        tau = self.config.tau
        for target, online in zip(self.target.parameters(), self.online.parameters(), strict=True):
            if tau == 1.0:
                target.copy_(online)
            else:
                target.lerp_(online, tau)

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimiser and step counter as tensors and plain Python values."""
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore `state_dict()` output into networks of the same shape."""
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        # A checkpoint from a build without fused Adam (or with it) must not switch the
        # code path this build can run.
        for group in self.optimizer.param_groups:
            group["fused"] = True if self.fused else None
            if self.fused:
                group["foreach"] = None
        self.steps = int(state["steps"])
        self._refresh_numpy_weights()
