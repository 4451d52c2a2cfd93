"""W's NumPy backend: its forward pass on views of the torch parameters, the backward pass of the
Bradley-Terry step and Adam's update, the same steps as torch's autograd up to float32 rounding
(`LearnerConfig.backend = "numpy"`), and the rewards the Q update reads (`numpy_weights`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn

if TYPE_CHECKING:
    from prefmorl_cli.preference.weight_learner import WeightNetwork

#: m of W's clipped output (1 + 2 m) sigmoid(x) - m, clipped to [0, 1] (`LearnerConfig.weight_output`):
#: 0 below sigmoid(x) = m / (1 + 2 m) (x < -2.4), 1 above (1 + m) / (1 + 2 m); 0.5 at x = 0, where a
#: zeroed head starts, as the sigmoid's.
CLIP_MARGIN = 0.1


def numpy_weights(network: WeightNetwork, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """W of the taken actions (B, n_objectives), as `network.select` computes it, in NumPy."""
    return NumpyForward(network, np.asarray(obs, dtype=np.float32), np.asarray(actions)).weights


def _numpy_layers(network: WeightNetwork) -> list[tuple[np.ndarray, np.ndarray]]:
    """(weight (out, in), bias) of every affine layer, body then head, as views of the parameters.

    The reward calls this on every replay batch, where fetching six views (and walking the module
    tree for them) costs more than the forward pass; so the views are kept on the network. Updates
    and `load_state_dict` write into the parameters in place, so the views stay current; a tensor
    whose storage was replaced (`.data = ...`) makes them be fetched again.
    """
    cached = network.__dict__.get("_numpy_layers")
    if cached is not None:
        tensors, pointers, layers = cached
        if all(t.data_ptr() == ptr for t, ptr in zip(tensors, pointers, strict=True)):
            return layers
    modules = [m for m in network.body if isinstance(m, nn.Linear)] + [network.head]
    tensors = [t for m in modules for t in (m.weight, m.bias)]
    layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in modules]
    network.__dict__["_numpy_layers"] = (tensors, [t.data_ptr() for t in tensors], layers)
    return layers


def _head_offsets(network: WeightNetwork) -> np.ndarray:
    """(n_objectives,) column of objective i's first head output: i * n_actions for W(s, a), else i."""
    offsets = network.__dict__.get("_head_offsets")
    if offsets is None:
        step = network.n_actions if network.inputs == "state-action" else 1
        offsets = network.__dict__["_head_offsets"] = np.arange(network.n_objectives) * step
    return offsets


def _leading_rows(
    network: WeightNetwork, name: str, rows: int, build: Callable[[int], np.ndarray]
) -> np.ndarray:
    """The first `rows` rows of a read-only array `build(size)` kept on `network` under `name`, built
    again (at least twice as large) when it is too short: its leading rows are contiguous."""
    cache = network.__dict__.setdefault("_leading_rows", {})
    kept = cache.get(name)
    if kept is None or len(kept) < rows:
        kept = build(max(rows, 2 * (0 if kept is None else len(kept))))
        kept.flags.writeable = False
        cache[name] = kept
    return kept[:rows]


def _zeros(network: WeightNetwork, rows: int, width: int) -> np.ndarray:
    """Read-only (rows, width) float32 zeros.

    NumPy's maximum against the scalar 0 takes a loop about 5x slower than against a contiguous
    array of zeros (74 against 14 us on a fit's 1,228 x 64 activations); the rows vary from call to
    call, so one array per width is kept and grown.
    """
    return _leading_rows(network, f"zeros {width}", rows, lambda size: np.zeros((size, width), np.float32))


def _row_starts(network: WeightNetwork, rows: int, width: int) -> np.ndarray:
    """(rows, 1) int64 flat index of each row's first head output in a C-contiguous (rows, width) array."""
    return _leading_rows(
        network,
        f"row starts {width}",
        rows,
        lambda size: np.arange(0, size * width, width, dtype=np.int64)[:, None],
    )


def numpy_heads(network: WeightNetwork, obs: np.ndarray) -> np.ndarray:
    """W's head outputs (rows, heads) for float32 observations (rows, obs_dim), in NumPy: the MLP's
    matrix products on `obs` alone (a network with an input; "constant" has none)."""
    return _activations(network, obs)[-1]


def numpy_head_weights(network: WeightNetwork, head: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """W of the taken actions (rows, n_objectives) from head outputs (rows, heads) of `network`'s
    kind (any network with the same inputs and helper scale gives the same answer)."""
    return _head_weights(network, head, _head_columns(network, head.shape, actions))[1]


def _activations(network: WeightNetwork, obs: np.ndarray) -> list[np.ndarray]:
    """[obs, every ReLU output, the head outputs] of the MLP's forward pass, on views of its parameters."""
    rows = len(obs)
    layers = _numpy_layers(network)
    h = obs
    outputs = [h]
    # In place where it changes nothing: this runs on every replay batch, where each temporary
    # array costs about as much as the arithmetic.
    for weight, bias in layers[:-1]:
        h = h @ weight.T
        h += bias
        np.maximum(h, _zeros(network, rows, h.shape[1]), out=h)
        outputs.append(h)
    weight, bias = layers[-1]
    head = h @ weight.T
    head += bias
    outputs.append(head)
    return outputs


def _head_columns(network: WeightNetwork, shape: tuple[int, ...], actions: np.ndarray) -> np.ndarray:
    """Flat index of head output (row, objective i, action a) in a C-contiguous head array of `shape`:
    i * n_actions + a for W(s, a), i for W(s)."""
    columns = _row_starts(network, shape[0], shape[1]) + _head_offsets(network)
    if network.inputs == "state-action":
        columns += np.asarray(actions)[:, None]
    return columns


def _head_weights(
    network: WeightNetwork, head: np.ndarray, columns: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    """(sigmoid of the taken actions' logits, the weights: the sigmoid (or the clipped output) times the
    helper scale);
    `columns` (`_head_columns`) picks the taken actions' heads of W(s, a) and is not read otherwise."""
    logits = head.reshape(-1)[columns] if network.inputs == "state-action" else head
    # This formula (not scipy's expit) is the one every stored run's reward was computed with:
    # 1 / (1 + exp(-x)) in float32, each operation as it was, written into one array.
    sigmoid = np.negative(logits, dtype=np.float32)
    with np.errstate(over="ignore"):
        np.exp(sigmoid, out=sigmoid)
    sigmoid += 1.0
    sigmoid = np.divide(1.0, sigmoid, out=sigmoid)
    weights = sigmoid
    if network.output == "clipped":
        margin = np.float32(CLIP_MARGIN)
        weights = np.clip(sigmoid * (np.float32(1.0) + 2 * margin) - margin, np.float32(0.0), np.float32(1.0))
    scale = network.scale
    return sigmoid, weights if scale is None else weights * scale


class NumpyForward:
    """W's forward pass in NumPy on views of the torch parameters, kept for the backward pass."""

    def __init__(self, network: WeightNetwork, obs: np.ndarray, actions: np.ndarray) -> None:
        self.network = network
        n, rows = network.n_objectives, len(obs)
        if network.inputs == "constant":
            self.layers: list[tuple[np.ndarray, np.ndarray]] = []
            self.activations: list[np.ndarray] = []
            logits = np.broadcast_to(network.constant.detach().numpy(), (rows, n))
            self.sigmoid, self.weights = _head_weights(network, logits, None)
            return
        self.layers = _numpy_layers(network)
        outputs = _activations(network, obs)
        self.activations, head = outputs[:-1], outputs[-1]
        self.head_shape = head.shape
        self.columns = _head_columns(network, head.shape, actions)
        self.sigmoid, self.weights = _head_weights(network, head, self.columns)

    def gradients(self, d_weights: np.ndarray) -> list[np.ndarray]:
        """d loss / d parameter, in `network.parameters()` order, from d loss / d weights (B, n)."""
        scale = self.network.scale
        d_logits = d_weights * self.sigmoid * (np.float32(1.0) - self.sigmoid)
        if self.network.output == "clipped":
            d_logits *= np.float32(1.0 + 2 * CLIP_MARGIN)  # the line's slope, straight through the clip
        if scale is not None:
            d_logits *= scale
        if self.network.inputs == "constant":
            return [d_logits.sum(axis=0)]
        dz = np.zeros(self.head_shape, dtype=np.float32)
        dz.reshape(-1)[self.columns] = d_logits
        grads: list[np.ndarray] = []
        for i in reversed(range(len(self.layers))):
            inputs = self.activations[i]
            grads += [dz.sum(axis=0), dz.T @ inputs]  # bias, weight (reversed below)
            if i:
                dh = dz @ self.layers[i][0]
                # `inputs` is a ReLU output: positive exactly where its pre-activation is.
                dh *= inputs > 0
                dz = dh
        return grads[::-1]


def numpy_adam(optimizer: torch.optim.Adam, grads: Sequence[np.ndarray]) -> None:
    """One step of torch's Adam (single-tensor form) on the optimiser's own parameters and state.

    The moments live in the optimiser's state tensors, so its state dict, checkpoints and a later
    torch step see exactly what a torch step would have left.
    """
    group = optimizer.param_groups[0]
    lr, (beta1, beta2), eps, decay = group["lr"], group["betas"], group["eps"], group["weight_decay"]
    for param, grad in zip(group["params"], grads, strict=True):
        state = optimizer.state[param]
        if not state:
            state["step"] = torch.tensor(0.0)
            state["exp_avg"] = torch.zeros_like(param, memory_format=torch.preserve_format)
            state["exp_avg_sq"] = torch.zeros_like(param, memory_format=torch.preserve_format)
        state["step"] += 1
        step = float(state["step"])
        value = param.detach().numpy()
        exp_avg, exp_avg_sq = state["exp_avg"].numpy(), state["exp_avg_sq"].numpy()
        if decay:
            grad = grad + np.float32(decay) * value
        exp_avg += (grad - exp_avg) * np.float32(1.0 - beta1)
        exp_avg_sq *= np.float32(beta2)
        exp_avg_sq += np.float32(1.0 - beta2) * grad * grad
        denom = np.sqrt(exp_avg_sq) / np.float32(math.sqrt(1.0 - beta2**step))
        denom += np.float32(eps)
        value -= np.float32(lr / (1.0 - beta1**step)) * exp_avg / denom
