"""K independent DQN members (K seeds of one setting) trained in lock-step in NumPy.

On a CPU without a GPU torch's per-call overhead dominates a `DQN.update` on these small
networks; a hand-written forward/backward/Adam in NumPy does the same arithmetic with fewer,
larger calls, and stacking the K members on a leading axis (`np.matmul` on (K, ...) arrays)
shares each call's overhead between them.

Member k is the same learner as a torch `DQN`: it starts from that agent's parameters and Adam
state, takes the same gradient step on the same batch up to float32 summation order (BLAS and
torch add in different orders), and exports and imports `DQN.state_dict()` bit for bit. Members
never interact: member k's parameters after an update are bit-identical whether it was updated
alone (K=1) or together with others, so sharing a process never changes a seed's result.

BLAS threads: OpenBLAS splits a matmul of these sizes over both cores. That helps a little on an
idle machine and waits for a core when the other one is busy (a sweep runs one process per core),
and a multi-threaded matmul rounds differently from a single-threaded one, so a run's result
depends on the thread count. This module leaves the process-wide setting alone (a per-call limit
would add threadpoolctl's overhead to every call); a caller should fix BLAS at one thread once per
process, e.g. `threadpoolctl.threadpool_limits(1, "blas")` around the training loop or
OPENBLAS_NUM_THREADS=1 before NumPy is imported. Members updated together stay bit-identical to
members updated alone under any fixed thread count: every member's matmul is its own BLAS call.
"""

from __future__ import annotations

import copy
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from prefmorl_cli.agents.dqn import DQN, _make_adam
from prefmorl_cli.config import DQNConfig

_BETA1 = 0.9
_BETA2 = 0.999
_EPS = 1e-8
_ALIGN_BYTES = 64
_ALIGN_FLOATS = _ALIGN_BYTES // 4


class EnsembleBatch(NamedTuple):
    """What one `QEnsemble.update` trains on: each member's batch of B transitions, stacked (K, B, ...)."""

    obs: np.ndarray
    """(K, B, obs_dim) float32."""
    actions: np.ndarray
    """(K, B) integer actions."""
    rewards: np.ndarray
    """(K, B) the scalar rewards the targets add (m-step returns for n-step windows)."""
    next_obs: np.ndarray
    """(K, B, obs_dim) float32: the state bootstrapped from."""
    terminated: np.ndarray
    """(K, B) bool."""
    truncated: np.ndarray
    """(K, B) bool."""
    discounts: np.ndarray | None = None
    """(K, B) float: replaces gamma per transition (gamma ** m for m-step returns); None: gamma."""
    sample_weights: np.ndarray | None = None
    """(K, B) float: importance weights of prioritised batches, each multiplying its sample's Huber
    gradient as `DQN.update(..., weights=...)` does; None: uniform."""


@dataclass(frozen=True)
class _Layer:
    """Where one affine layer lives in a member's flat parameter row: weight (in, out), then bias."""

    fan_in: int
    fan_out: int
    offset: int

    @property
    def bias_offset(self) -> int:
        return self.offset + self.fan_in * self.fan_out

    @property
    def end(self) -> int:
        return self.bias_offset + self.fan_out


def _layout(obs_dim: int, n_actions: int, hidden: tuple[int, ...]) -> tuple[list[_Layer], int]:
    """The layers in torch's parameter order and the padded row length."""
    widths = (obs_dim, *hidden, n_actions)
    layers: list[_Layer] = []
    offset = 0
    for fan_in, fan_out in zip(widths[:-1], widths[1:], strict=True):
        layers.append(_Layer(fan_in, fan_out, offset))
        offset = layers[-1].end
    # Every member's row starts on the same 64-byte boundary, so that any SIMD kernel that
    # peels for alignment treats member k of a K-ensemble exactly as the only member of a
    # 1-ensemble (part of what makes batched members bit-identical to solo ones).
    return layers, -(-offset // _ALIGN_FLOATS) * _ALIGN_FLOATS


def _aligned_zeros(rows: int, cols: int) -> np.ndarray:
    raw = np.zeros(rows * cols + _ALIGN_FLOATS, dtype=np.float32)
    start = (-raw.ctypes.data % _ALIGN_BYTES) // 4
    return raw[start : start + rows * cols].reshape(rows, cols)


class _Params:
    """A flat (K, P) float32 array with per-layer views W (K, in, out) and b (K, out)."""

    def __init__(self, layers: list[_Layer], members: int, width: int) -> None:
        self.flat = _aligned_zeros(members, width)
        self.weights = [
            self.flat[:, layer.offset : layer.bias_offset].reshape(members, layer.fan_in, layer.fan_out)
            for layer in layers
        ]
        self.biases = [self.flat[:, layer.bias_offset : layer.end] for layer in layers]
        self._zeros: dict[tuple[int, ...], np.ndarray] = {}
        # A reshape that silently copied would make every update write to a detached array.
        for view in (*self.weights, *self.biases):
            if not np.shares_memory(view, self.flat):
                raise RuntimeError("parameter view does not share memory with the flat array")

    def _zeros_like(self, z: np.ndarray) -> np.ndarray:
        # NumPy's maximum against a scalar (or any broadcast operand) takes a slower loop than
        # against a contiguous array of the same shape; a few shapes ever occur (batch, acting).
        zeros = self._zeros.get(z.shape)
        if zeros is None:
            zeros = self._zeros[z.shape] = np.zeros(z.shape, dtype=np.float32)
        return zeros

    def forward(self, x: np.ndarray) -> list[np.ndarray]:
        """[x, h_1, ..., h_L, q]: the input, every ReLU output and the Q-values."""
        outputs = [x]
        last = len(self.weights) - 1
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            z = np.matmul(outputs[-1], weight)
            z += bias[:, None, :]
            if i < last:
                np.maximum(z, self._zeros_like(z), out=z)
            outputs.append(z)
        return outputs


def _module_metadata(n_hidden: int) -> OrderedDict[str, dict[str, int]]:
    """What `QNetwork.state_dict()` attaches as `_metadata`: version 1 for every module."""
    names = ["", "net"] + [f"net.{i}" for i in range(2 * n_hidden + 1)]
    return OrderedDict((name, {"version": 1}) for name in names)


def _as_array(value: Any) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return np.asarray(value)


def _checked(name: str, value: Any, shape: tuple[int, ...], kinds: str, what: str) -> np.ndarray:
    array = np.asarray(value)
    if array.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {array.shape}")
    if array.dtype.kind not in kinds:
        raise ValueError(f"{name}: expected {what}, got dtype {array.dtype}")
    return array


class QEnsemble:
    """K DQN members with stacked parameters; every call takes and returns (K, B, ...) arrays."""

    def __init__(self, obs_dim: int, n_actions: int, config: DQNConfig, members: int) -> None:
        if members < 1:
            raise ValueError(f"members must be positive, got {members}")
        self.obs_dim = obs_dim
        self.n_actions = n_actions
        self.config = config
        self.members = members
        self._layers, self._width = _layout(obs_dim, n_actions, config.hidden)
        self._online = _Params(self._layers, members, self._width)
        self._target = _Params(self._layers, members, self._width)
        self._grad = _Params(self._layers, members, self._width)
        self._exp_avg = _Params(self._layers, members, self._width)
        self._exp_avg_sq = _Params(self._layers, members, self._width)
        self._scratch = (_aligned_zeros(members, self._width), _aligned_zeros(members, self._width))
        self._steps = np.zeros(members, dtype=np.int64)
        self._adam_steps = np.zeros(members, dtype=np.int64)
        # The exact param_groups a `DQN` of this config saves (fused flag of this torch build
        # included); Adam on placeholder tensors draws nothing from torch's global generator.
        placeholders = [torch.nn.Parameter(torch.zeros(1)) for _ in range(2 * len(self._layers))]
        self._param_groups = _make_adam(placeholders, config.learning_rate)[0].state_dict()["param_groups"]
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray | None] | None = None  # td, Q(s, a), weights

    @classmethod
    def from_agents(cls, agents: Sequence[DQN]) -> QEnsemble:
        """An ensemble whose member k starts exactly where `agents[k]` is (weights, Adam, steps)."""
        if not agents:
            raise ValueError("from_agents needs at least one agent")
        first = agents[0]
        for k, agent in enumerate(agents):
            same = (agent.obs_dim, agent.n_actions, agent.config) == (
                first.obs_dim,
                first.n_actions,
                first.config,
            )
            if not same:
                raise ValueError(f"agent {k} differs from agent 0 in obs_dim, n_actions or config")
        ensemble = cls(first.obs_dim, first.n_actions, first.config, len(agents))
        for k, agent in enumerate(agents):
            ensemble.load_member_state_dict(k, agent.state_dict())
        return ensemble

    @property
    def steps(self) -> np.ndarray:
        """Gradient steps taken by each member, (K,) int64 (a copy)."""
        return self._steps.copy()

    # --- acting ------------------------------------------------------------------------------

    def _checked_obs(self, name: str, obs: Any, batch: int | None = None) -> np.ndarray:
        array = np.asarray(obs)
        if array.ndim != 3 or array.shape[0] != self.members or array.shape[2] != self.obs_dim:
            expected = f"({self.members}, {'B' if batch is None else batch}, {self.obs_dim})"
            raise ValueError(f"{name}: expected shape {expected}, got {array.shape}")
        if batch is not None and array.shape[1] != batch:
            raise ValueError(
                f"{name}: expected shape ({self.members}, {batch}, {self.obs_dim}), got {array.shape}"
            )
        if array.dtype.kind not in "fiu":
            raise ValueError(f"{name}: expected real numbers, got dtype {array.dtype}")
        return array.astype(np.float32, copy=False)

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Online Q-values (K, B, n_actions) for observations (K, B, obs_dim)."""
        return self._online.forward(self._checked_obs("obs", obs))[-1]

    def greedy(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions (K, B) int64; ties go to the first action."""
        return self.q_values(obs).argmax(axis=2)

    def act(self, obs: np.ndarray, epsilon: float, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """Epsilon-greedy actions (K, B) int64; member k draws from `rngs[k]` exactly what `DQN.act` draws."""
        obs = self._checked_obs("obs", obs)
        if len(rngs) != self.members:
            raise ValueError(f"rngs: expected {self.members} generators, got {len(rngs)}")
        u = np.empty((self.members, 2, obs.shape[1]))
        for k, rng in enumerate(rngs):
            rng.random(out=u[k])
        explore = u[:, 0] < epsilon
        random_actions = (u[:, 1] * self.n_actions).astype(np.int64)
        if explore.all():
            return random_actions
        return np.where(explore, random_actions, self.greedy(obs))

    # --- learning ----------------------------------------------------------------------------

    def update(self, batch: EnsembleBatch) -> None:
        """One gradient step of every member on its own batch of `batch` (leading dims (K, B)).

        The loss, mean Q(s, a) and TD errors of this step are available afterwards from
        `last_losses`, `last_q_means` and `last_td`, computed only when asked for.
        """
        obs = self._checked_obs("obs", batch.obs)
        size = obs.shape[1]
        next_obs = self._checked_obs("next_obs", batch.next_obs, size)
        shape = (self.members, size)
        actions = _checked("actions", batch.actions, shape, "iu", "integer actions")
        if size and (actions.min() < 0 or actions.max() >= self.n_actions):
            raise ValueError(
                f"actions: expected values in [0, {self.n_actions}), got {actions.min()}..{actions.max()}"
            )
        rewards = _checked("rewards", batch.rewards, shape, "fiu", "real rewards")
        rewards = rewards.astype(np.float32, copy=False)
        terminated = _checked("terminated", batch.terminated, shape, "b", "bool")
        truncated = _checked("truncated", batch.truncated, shape, "b", "bool")
        dones = terminated if self.config.bootstrap_on_truncation else terminated | truncated
        discounts = batch.discounts
        if discounts is not None:
            discounts = _checked("discounts", discounts, shape, "f", "real discounts").astype(np.float32)
        sample_weights = batch.sample_weights
        if sample_weights is not None:
            sample_weights = _checked("sample_weights", sample_weights, shape, "f", "real weights")
            sample_weights = sample_weights.astype(np.float32)

        if self.config.double_dqn:
            # The online net sees s and s' in one pass: half the matmul calls of two passes.
            outputs = self._online.forward(np.concatenate((obs, next_obs), axis=1))
            next_q_online: np.ndarray | None = outputs[-1][:, size:]
        else:
            # The max bootstrap never reads Q_online(s'): a quarter of the update's products saved.
            outputs = self._online.forward(obs)
            next_q_online = None
        q_all = outputs[-1]
        targets = self._td_targets(next_q_online, next_obs, rewards, dones, discounts)
        index = self._action_index(actions, q_all.shape[1])
        q_taken = q_all.reshape(-1)[index].reshape(shape)
        td = q_taken - targets
        self._backward(outputs, self._huber_grad(td, actions, sample_weights), size)
        self._clip_grad_norm()
        self._adam_step()
        self._steps += 1
        self._update_targets()
        self._last = (td, q_taken, sample_weights)

    def _action_index(self, actions: np.ndarray, rows: int) -> np.ndarray:
        """Flat indices of Q(s, a) into a C-contiguous (K, rows, n_actions) array."""
        k, b = actions.shape
        base = (np.arange(k)[:, None] * rows + np.arange(b)) * self.n_actions
        return (base + actions).reshape(-1)

    def _td_targets(
        self,
        next_q_online: np.ndarray | None,
        next_obs: np.ndarray,
        rewards: np.ndarray,
        dones: np.ndarray,
        discounts: np.ndarray | None = None,
    ) -> np.ndarray:
        """y = r + gamma * (1 - done) * Q_target(s', a'), as `DQN.td_targets`; no gradient flows into it."""
        next_q_target = self._target.forward(next_obs)[-1]
        if next_q_online is not None:  # Double DQN
            next_actions = next_q_online.argmax(axis=2)
            next_q = next_q_target.reshape(-1)[self._action_index(next_actions, next_obs.shape[1])]
            next_q = next_q.reshape(next_actions.shape)
        else:
            next_q = next_q_target.max(axis=2)
        not_done = (~dones).astype(np.float32)
        if discounts is not None:
            return rewards + discounts * not_done * next_q
        return rewards + np.float32(self.config.gamma) * not_done * next_q

    def _huber_grad(
        self, td: np.ndarray, actions: np.ndarray, weights: np.ndarray | None = None
    ) -> np.ndarray:
        """d loss / d Q (K, B, n_actions) of the batch-mean Huber loss (beta 1): clip(q - y) / B.

        With `weights` (K, B), of the batch mean of weights * Huber: weights * clip(q - y) / B.
        """
        k, b = td.shape
        grad = np.clip(td, -1.0, 1.0)
        grad *= np.float32(1.0) / np.float32(b)
        if weights is not None:
            grad *= weights
        dq = np.zeros((k, b, self.n_actions), dtype=np.float32)
        dq.reshape(-1)[self._action_index(actions, b)] = grad.reshape(-1)
        return dq

    def _backward(self, outputs: list[np.ndarray], dz: np.ndarray, batch: int) -> None:
        """Gradients of every layer into `self._grad`, through the first `batch` rows of `outputs`."""
        for i in reversed(range(len(self._layers))):
            inputs = outputs[i][:, :batch]
            np.matmul(inputs.transpose(0, 2, 1), dz, out=self._grad.weights[i])
            np.add.reduce(dz, axis=1, out=self._grad.biases[i])
            if i:
                dh = np.matmul(dz, self._online.weights[i].transpose(0, 2, 1))
                # `inputs` is the ReLU output, positive exactly where the pre-activation is.
                dh *= inputs > 0
                dz = dh

    def _clip_grad_norm(self) -> None:
        """`torch.nn.utils.clip_grad_norm_` per member: scale by min(1, max_norm / (norm + 1e-6))."""
        grad = self._grad.flat
        norms = np.sqrt(np.vecdot(grad, grad))
        coef = np.float32(self.config.max_grad_norm) / (norms + np.float32(1e-6))
        np.minimum(coef, np.float32(1.0), out=coef)
        # Multiplying by exactly 1.0 changes nothing, so the common unclipped step skips it;
        # a NaN coefficient still propagates as in torch.
        if not (coef == 1.0).all():
            grad *= coef[:, None]

    def _adam_scalars(self) -> tuple[np.ndarray | np.float32, np.ndarray | np.float32]:
        """Step size lr / bc1 and sqrt(bc2) as torch computes them (double, then float32)."""
        lr = self.config.learning_rate

        def scalars(step: int) -> tuple[float, float]:
            return lr / (1.0 - _BETA1**step), (1.0 - _BETA2**step) ** 0.5

        steps = self._adam_steps
        if (steps == steps[0]).all():
            step_size, bc2_sqrt = scalars(int(steps[0]))
            return np.float32(step_size), np.float32(bc2_sqrt)
        pairs = np.array([scalars(int(s)) for s in steps], dtype=np.float32)
        return pairs[:, :1], pairs[:, 1:]

    def _adam_step(self) -> None:
        """Torch's Adam (no weight decay, no amsgrad) on every member's whole parameter row at once."""
        self._adam_steps += 1
        step_size, bc2_sqrt = self._adam_scalars()
        grad, exp_avg, exp_avg_sq = self._grad.flat, self._exp_avg.flat, self._exp_avg_sq.flat
        scratch, update = self._scratch
        exp_avg *= np.float32(_BETA1)
        np.multiply(grad, np.float32(1.0 - _BETA1), out=scratch)
        exp_avg += scratch
        np.multiply(grad, grad, out=scratch)
        scratch *= np.float32(1.0 - _BETA2)
        exp_avg_sq *= np.float32(_BETA2)
        exp_avg_sq += scratch
        denom = np.sqrt(exp_avg_sq, out=scratch)
        denom /= bc2_sqrt
        denom += np.float32(_EPS)
        np.multiply(exp_avg, step_size, out=update)
        update /= denom
        self._online.flat -= update

    def _update_targets(self) -> None:
        due = self._steps % self.config.target_update_interval == 0
        if due.all():
            self._move_target(slice(None))
        elif due.any():
            self._move_target(np.flatnonzero(due))

    def _move_target(self, rows: slice | np.ndarray) -> None:
        """Hard copy for tau == 1, else torch's `lerp_(online, tau)` (its formula for either half of tau)."""
        online, target = self._online.flat[rows], self._target.flat
        tau = np.float32(self.config.tau)
        if self.config.tau == 1.0:
            target[rows] = online
            return
        diff = online - target[rows]
        if abs(self.config.tau) < 0.5:
            target[rows] += tau * diff
        else:
            target[rows] = online - diff * (np.float32(1.0) - tau)

    def last_losses(self) -> np.ndarray:
        """Huber loss (K,) of the last update (importance-weighted if it was), as `DQN.update` reports it."""
        td, _, weights = self._last_step()
        td = np.abs(td)
        huber = np.where(td < 1.0, 0.5 * td * td, td - 0.5)
        return (huber if weights is None else weights * huber).mean(axis=1)

    def last_q_means(self) -> np.ndarray:
        """Mean Q(s, a) (K,) of the last update's batch."""
        return self._last_step()[1].mean(axis=1)

    def last_td(self) -> np.ndarray:
        """TD errors Q(s, a) - y (K, B) float32 of the last update's batches, before the step (a copy).

        What prioritised replay sets each member's priorities from, as `DQN.last_td` is for one agent.
        """
        return self._last_step()[0].copy()

    def _last_step(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        if self._last is None:
            raise ValueError("no update has been taken yet")
        return self._last

    # --- checkpoints -------------------------------------------------------------------------

    def _check_member(self, k: int) -> None:
        if not 0 <= k < self.members:
            raise ValueError(f"member must be in [0, {self.members}), got {k}")

    def _param_arrays(self, params: _Params, k: int) -> list[np.ndarray]:
        """Member k's parameters in torch's order and shapes (weights (out, in)), as copies."""
        arrays = []
        for weight, bias in zip(params.weights, params.biases, strict=True):
            arrays += [weight[k].T.copy(), bias[k].copy()]
        return arrays

    def _checked_params(self, arrays: list[np.ndarray], what: str) -> list[np.ndarray]:
        """`arrays` in torch's order, checked against this network's shapes and cast to float32."""
        expected = [
            shape for layer in self._layers for shape in ((layer.fan_out, layer.fan_in), (layer.fan_out,))
        ]
        got = [array.shape for array in arrays]
        if got != expected:
            raise ValueError(f"{what}: expected parameter shapes {expected}, got {got}")
        return [array.astype(np.float32, copy=False) for array in arrays]

    def _set_params(self, params: _Params, k: int, arrays: list[np.ndarray]) -> None:
        for i, (weight, bias) in enumerate(zip(params.weights, params.biases, strict=True)):
            weight[k] = arrays[2 * i].T
            bias[k] = arrays[2 * i + 1]

    def _module_keys(self) -> list[str]:
        return [f"net.{2 * i}.{name}" for i in range(len(self._layers)) for name in ("weight", "bias")]

    def _module_state(self, params: _Params, k: int) -> OrderedDict[str, torch.Tensor]:
        state = OrderedDict(
            (key, torch.from_numpy(array))
            for key, array in zip(self._module_keys(), self._param_arrays(params, k), strict=True)
        )
        state._metadata = _module_metadata(len(self._layers) - 1)  # type: ignore[attr-defined]
        return state

    def _module_arrays(self, state: Any, what: str) -> list[np.ndarray]:
        keys = self._module_keys()
        if set(state) != set(keys):
            raise ValueError(f"{what}: expected keys {keys}, got {sorted(state)}")
        return self._checked_params([_as_array(state[key]) for key in keys], what)

    def _optimizer_state(self, k: int) -> dict[str, Any]:
        state: dict[int, dict[str, torch.Tensor]] = {}
        step = int(self._adam_steps[k])
        if step:
            moments = zip(
                self._param_arrays(self._exp_avg, k), self._param_arrays(self._exp_avg_sq, k), strict=True
            )
            for index, (exp_avg, exp_avg_sq) in enumerate(moments):
                state[index] = {
                    "step": torch.tensor(float(step), dtype=torch.float32),
                    "exp_avg": torch.from_numpy(exp_avg),
                    "exp_avg_sq": torch.from_numpy(exp_avg_sq),
                }
        return {"state": state, "param_groups": copy.deepcopy(self._param_groups)}

    def _check_param_groups(self, groups: Any) -> None:
        """Refuse Adam settings this implementation does not compute with."""
        if len(groups) != 1:
            raise ValueError(f"optimizer: expected one param group, got {len(groups)}")
        group, expected = groups[0], self._param_groups[0]
        for key in ("lr", "betas", "eps", "weight_decay", "amsgrad", "maximize"):
            if key in group and tuple(np.atleast_1d(group[key])) != tuple(np.atleast_1d(expected[key])):
                raise ValueError(f"optimizer: {key} is {group[key]}, this ensemble uses {expected[key]}")

    def _optimizer_arrays(self, state: Any) -> tuple[int, list[np.ndarray] | None, list[np.ndarray] | None]:
        """(Adam step, exp_avg, exp_avg_sq) from a torch Adam state dict; no moments before the first step."""
        self._check_param_groups(state["param_groups"])
        per_param = state["state"]
        if not per_param:
            return 0, None, None
        n_params = 2 * len(self._layers)
        if set(per_param) != set(range(n_params)):
            raise ValueError(
                f"optimizer: expected state for params 0..{n_params - 1}, got {sorted(per_param)}"
            )
        steps = {float(_as_array(per_param[i]["step"])) for i in range(n_params)}
        if len(steps) != 1:
            raise ValueError(f"optimizer: parameters were stepped unequally ({sorted(steps)})")
        exp_avg, exp_avg_sq = (
            self._checked_params([_as_array(per_param[i][name]) for i in range(n_params)], name)
            for name in ("exp_avg", "exp_avg_sq")
        )
        return int(steps.pop()), exp_avg, exp_avg_sq

    def member_state_dict(self, k: int) -> dict[str, Any]:
        """Member k in the format of `DQN.state_dict()`, as copies (loadable by `DQN.load_state_dict`)."""
        self._check_member(k)
        return {
            "online": self._module_state(self._online, k),
            "target": self._module_state(self._target, k),
            "optimizer": self._optimizer_state(k),
            "steps": int(self._steps[k]),
        }

    def load_member_state_dict(self, k: int, state: dict[str, Any]) -> None:
        """Restore member k from `DQN.state_dict()` output (tensors or numpy arrays).

        Everything is checked before anything is written, so a bad state leaves member k as it was.
        """
        self._check_member(k)
        online = self._module_arrays(state["online"], "online")
        target = self._module_arrays(state["target"], "target")
        adam_step, exp_avg, exp_avg_sq = self._optimizer_arrays(state["optimizer"])
        steps = int(state["steps"])
        self._set_params(self._online, k, online)
        self._set_params(self._target, k, target)
        if exp_avg is None or exp_avg_sq is None:
            self._exp_avg.flat[k] = 0.0
            self._exp_avg_sq.flat[k] = 0.0
        else:
            self._set_params(self._exp_avg, k, exp_avg)
            self._set_params(self._exp_avg_sq, k, exp_avg_sq)
        self._adam_steps[k] = adam_step
        self._steps[k] = steps
