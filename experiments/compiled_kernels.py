"""How much compiled code would save on the two largest parts of a pmorl run.

The Q ensemble's Double-DQN update and W's Bradley-Terry step, written once more as numba kernels:
the matrix products through BLAS (`np.dot`), every elementwise step (bias, ReLU, sigmoid, the Huber
and BCE gradients, the gradient-norm clip, Adam) fused into loops. Each kernel is first checked
against the package's own step on the same inputs (same arithmetic up to float32 rounding), then
timed against it, one thread, by the bench's timer (best of three means). The W kernel covers the
default W (state-action inputs, no helper cap, return scale 1), and its pairs are drawn and
labelled by the learner's own helpers, so that they are exactly what `WeightLearner.fit` would
train on.

    pip install numba
    python experiments/compiled_kernels.py

Not part of the package (numba is not a dependency): the README's Speed section cites its figures.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Callable

# One BLAS thread for every BLAS loaded later too (numba's comes with SciPy), as in a training run.
for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from numba import literal_unroll, njit  # noqa: E402

from prefmorl_cli.agents.dqn import DQN  # noqa: E402
from prefmorl_cli.agents.numpy_ensemble import EnsembleBatch, QEnsemble  # noqa: E402
from prefmorl_cli.bench import _seconds_per_call  # noqa: E402
from prefmorl_cli.config import DQNConfig, LearnerConfig  # noqa: E402
from prefmorl_cli.experiment.runner import one_thread  # noqa: E402
from prefmorl_cli.preference.trajectory_buffer import Trajectory  # noqa: E402
from prefmorl_cli.preference.weight_learner import EventSteps, WeightLearner, _Pairs  # noqa: E402

BETA1, BETA2, ADAM_EPS = 0.9, 0.999, 1e-8
OBS_DIM, N_ACTIONS, N_OBJECTIVES = 10, 4, 3


@njit(cache=True, fastmath=True)
def _affine(x, weight, bias, relu):
    z = np.dot(x, weight)
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            v = z[i, j] + bias[j]
            z[i, j] = v if (not relu or v > 0.0) else 0.0
    return z


@njit(cache=True, fastmath=True)
def _relu_backward(grad, activation):
    for i in range(grad.shape[0]):
        for j in range(grad.shape[1]):
            if activation[i, j] <= 0.0:
                grad[i, j] = 0.0


@njit(cache=True, fastmath=True)
def _adam(param, grad, exp_avg, exp_avg_sq, coef, step_size, bc2_sqrt):
    for i in range(param.size):
        g = grad[i] * coef
        exp_avg[i] = BETA1 * exp_avg[i] + (1.0 - BETA1) * g
        exp_avg_sq[i] = BETA2 * exp_avg_sq[i] + (1.0 - BETA2) * g * g
        param[i] -= step_size * exp_avg[i] / (np.sqrt(exp_avg_sq[i]) / bc2_sqrt + ADAM_EPS)


@njit(cache=True, fastmath=True)
def _adam_layers(params, grads, exp_avg, exp_avg_sq, coef, step_size, bc2_sqrt):
    """`_adam` on each of the six (W0, b0, W1, b1, W2, b2) arrays."""
    for i in literal_unroll((0, 1, 2, 3, 4, 5)):  # the six arrays differ in shape: one loop body each
        param, grad, m, v = params[i].ravel(), grads[i].ravel(), exp_avg[i].ravel(), exp_avg_sq[i].ravel()
        _adam(param, grad, m, v, coef, step_size, bc2_sqrt)


@njit(cache=True)
def _member(layers, k):
    """Member k's (W0, b0, W1, b1, W2, b2) of stacked (K, ...) layers."""
    return layers[0][k], layers[1][k], layers[2][k], layers[3][k], layers[4][k], layers[5][k]


@njit(cache=True, fastmath=True)
def q_update(
    online,
    target,
    grads,
    exp_avg,
    exp_avg_sq,
    obs,
    actions,
    rewards,
    next_obs,
    dones,
    gamma,
    lr,
    step,
    max_norm,
):
    """One Double-DQN step of every member k (the default DQN: hard target copies are left out, as the
    timing loop never reaches one); each tuple holds (W0, b0, W1, b1, W2, b2), stacked (K, ...)."""
    members, batch, _ = obs.shape
    step_size = np.float32(lr / (1.0 - BETA1**step))
    bc2_sqrt = np.float32(np.sqrt(1.0 - BETA2**step))
    for k in range(members):
        w0, b0, w1, b1, w2, b2 = _member(online, k)
        x = np.empty((2 * batch, obs.shape[2]), np.float32)
        x[:batch] = obs[k]
        x[batch:] = next_obs[k]
        h1 = _affine(x, w0, b0, True)
        h2 = _affine(h1, w1, b1, True)
        q = _affine(h2, w2, b2, False)
        t1 = _affine(next_obs[k], target[0][k], target[1][k], True)
        t2 = _affine(t1, target[2][k], target[3][k], True)
        next_q = _affine(t2, target[4][k], target[5][k], False)
        n_actions = q.shape[1]
        dq = np.zeros((batch, n_actions), np.float32)
        for i in range(batch):
            best = 0
            for a in range(1, n_actions):
                if q[batch + i, a] > q[batch + i, best]:
                    best = a
            y = rewards[k, i] + gamma * (0.0 if dones[k, i] else 1.0) * next_q[i, best]
            td = q[i, actions[k, i]] - y
            dq[i, actions[k, i]] = min(max(td, -1.0), 1.0) / batch
        g0, gb0, g1, gb1, g2, gb2 = _member(grads, k)
        g2[:] = np.dot(h2[:batch].T, dq)
        gb2[:] = dq.sum(axis=0)
        dh2 = np.dot(dq, w2.T)
        _relu_backward(dh2, h2[:batch])
        g1[:] = np.dot(h1[:batch].T, dh2)
        gb1[:] = dh2.sum(axis=0)
        dh1 = np.dot(dh2, w1.T)
        _relu_backward(dh1, h1[:batch])
        g0[:] = np.dot(x[:batch].T, dh1)
        gb0[:] = dh1.sum(axis=0)
        norm = np.sqrt(
            (g0**2).sum() + (gb0**2).sum() + (g1**2).sum() + (gb1**2).sum() + (g2**2).sum() + (gb2**2).sum()
        )
        coef = min(1.0, max_norm / (norm + 1e-6))
        layers = (w0, b0, w1, b1, w2, b2)
        _adam_layers(
            layers, _member(grads, k), _member(exp_avg, k), _member(exp_avg_sq, k), coef, step_size, bc2_sqrt
        )


@njit(cache=True, fastmath=True)
def w_step(
    params,
    grads,
    exp_avg,
    exp_avg_sq,
    obs,
    actions,
    objectives,
    rows,
    segment,
    count,
    pos_a,
    pos_b,
    labels,
    n_hold,
    n_actions,
    lr,
    step,
):
    """One Bradley-Terry step of W(s, a) on the pairs' event rows; R_hat before it and the loss."""
    w0, b0, w1, b1, w2, b2 = params
    x, taken, r = obs[rows], actions[rows], objectives[rows]
    n_rows, n_objectives = r.shape
    h1 = _affine(x, w0, b0, True)
    h2 = _affine(h1, w1, b1, True)
    z = _affine(h2, w2, b2, False)
    weights = np.empty((n_rows, n_objectives), np.float32)
    returns = np.zeros(count, np.float32)
    for i in range(n_rows):
        total = np.float32(0.0)
        for o in range(n_objectives):
            w = 1.0 / (1.0 + np.exp(-z[i, o * n_actions + taken[i]]))
            weights[i, o] = w
            total += w * r[i, o]
        returns[segment[i]] += total
    trained = len(pos_a) - n_hold
    d_returns = np.zeros(count, np.float32)
    loss = 0.0
    for p in range(n_hold, len(pos_a)):
        d = returns[pos_a[p]] - returns[pos_b[p]]
        y = labels[p]
        loss += max(d, 0.0) - d * y + np.log1p(np.exp(-abs(d)))
        g = (1.0 / (1.0 + np.exp(-d)) - y) / trained
        d_returns[pos_a[p]] += g
        d_returns[pos_b[p]] -= g
    dz = np.zeros_like(z)
    for i in range(n_rows):
        for o in range(n_objectives):
            w = weights[i, o]
            dz[i, o * n_actions + taken[i]] = d_returns[segment[i]] * r[i, o] * w * (1.0 - w)
    g0, gb0, g1, gb1, g2, gb2 = grads
    g2[:] = np.dot(h2.T, dz)
    gb2[:] = dz.sum(axis=0)
    dh2 = np.dot(dz, w2.T)
    _relu_backward(dh2, h2)
    g1[:] = np.dot(h1.T, dh2)
    gb1[:] = dh2.sum(axis=0)
    dh1 = np.dot(dh2, w1.T)
    _relu_backward(dh1, h1)
    g0[:] = np.dot(x.T, dh1)
    gb0[:] = dh1.sum(axis=0)
    step_size = np.float32(lr / (1.0 - BETA1**step))
    bc2_sqrt = np.float32(np.sqrt(1.0 - BETA2**step))
    _adam_layers(params, grads, exp_avg, exp_avg_sq, 1.0, step_size, bc2_sqrt)
    return returns, loss / trained


def microseconds(call: Callable[[], object]) -> float:
    """Microseconds per call: the best of three means over about half a second each (`bench`'s timer)."""
    return 1e6 * _seconds_per_call(call, budget=0.5)


def zeros_like_each(arrays: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
    return tuple(np.zeros_like(a) for a in arrays)


def relative_gap(mine: list[np.ndarray], theirs: list[np.ndarray]) -> float:
    """Largest elementwise difference over the arrays, relative to the largest of `theirs`."""
    scale = max(float(np.abs(b).max()) for b in theirs)
    return max(float(np.abs(a - b).max()) for a, b in zip(mine, theirs, strict=True)) / scale


def check(what: str, gap: float, bound: float) -> None:
    # A kernel that computes something else would time the wrong work: stop instead of printing.
    if not gap <= bound:
        raise SystemExit(f"compiled {what}: {gap:.1e} away from the package's (bound {bound:.0e})")


def layer_arrays(state: dict[str, torch.Tensor]) -> list[np.ndarray]:
    """A torch MLP state dict as [W0 (in, out), b0, W1, b1, ...]: float32 copies, never views."""
    return [
        np.array(t.numpy().T if t.ndim == 2 else t.numpy(), dtype=np.float32, order="C")
        for t in state.values()
    ]


def q_case(members: int, batch: int, rng: np.random.Generator) -> None:
    config = DQNConfig()
    torch.manual_seed(0)  # torch's default init for every member, as `train` builds its agents
    ensemble = QEnsemble.from_agents([DQN(OBS_DIM, N_ACTIONS, config) for _ in range(members)])
    states = [ensemble.member_state_dict(k) for k in range(members)]
    online = tuple(np.stack(a) for a in zip(*(layer_arrays(s["online"]) for s in states), strict=True))
    target = tuple(np.stack(a) for a in zip(*(layer_arrays(s["target"]) for s in states), strict=True))
    grads, exp_avg, exp_avg_sq = zeros_like_each(online), zeros_like_each(online), zeros_like_each(online)
    obs = rng.random((members, batch, OBS_DIM), dtype=np.float32)
    next_obs = rng.random((members, batch, OBS_DIM), dtype=np.float32)
    actions = rng.integers(0, N_ACTIONS, (members, batch))
    rewards = rng.random((members, batch), dtype=np.float32)
    dones = rng.random((members, batch)) < 0.05
    truncated = np.zeros((members, batch), dtype=bool)
    gamma, lr, clip = np.float32(config.gamma), config.learning_rate, config.max_grad_norm
    batch_args = (obs, actions, rewards, next_obs, dones)
    ensemble_batch = EnsembleBatch(obs, actions, rewards, next_obs, dones, truncated)

    ensemble.update(ensemble_batch)
    q_update(online, target, grads, exp_avg, exp_avg_sq, *batch_args, gamma, lr, 1, clip)
    # Adam's first step moves every parameter by about lr times its gradient's sign, so the
    # gradients are compared too (through the ensemble's gradient buffer), not only the parameters.
    mine = [online[i][k] for k in range(members) for i in range(6)]
    theirs = [a for k in range(members) for a in layer_arrays(ensemble.member_state_dict(k)["online"])]
    gap = relative_gap(mine, theirs)
    reference = ensemble._grad
    their_grads = [
        (reference.weights, reference.biases)[i % 2][i // 2][k] for k in range(members) for i in range(6)
    ]
    grad_gap = relative_gap([grads[i][k] for k in range(members) for i in range(6)], their_grads)
    check("Q update's parameters", gap, 1e-5)
    check("Q update's gradients", grad_gap, 1e-4)

    steps = iter(range(2, 10**9))
    compiled = microseconds(
        lambda: q_update(
            online, target, grads, exp_avg, exp_avg_sq, *batch_args, gamma, lr, next(steps), clip
        )
    )
    numpy_step = microseconds(lambda: ensemble.update(ensemble_batch))
    print(
        f"Q update, {members} member(s), batch {batch}: QEnsemble.update {numpy_step:,.0f} us, "
        f"compiled {compiled:,.0f} us (relative gaps after one step: parameters {gap:.1e}, "
        f"gradients {grad_gap:.1e})"
    )


def synthetic_trajectories(count: int, events: int, rng: np.random.Generator) -> list[Trajectory]:
    """A full trajectory buffer's worth of episodes with `events` event steps each."""
    return [
        Trajectory(
            evaluation=rng.integers(0, 8, N_OBJECTIVES).astype(np.float64),
            obs=rng.random((events, OBS_DIM), dtype=np.float32),
            actions=rng.integers(0, N_ACTIONS, events),
            objectives=(rng.random((events, N_OBJECTIVES)) < 0.3).astype(np.float32),
        )
        for _ in range(count)
    ]


def w_pairs(learner: WeightLearner, steps: EventSteps, rng: np.random.Generator) -> _Pairs:
    """One update's pairs, drawn and labelled by `WeightLearner.fit`'s own helper (ties skipped)."""
    drawn = None
    while drawn is None:
        drawn = learner._labelled_pairs(steps, None, rng)
    return drawn[0]


def w_case(events: int, rng: np.random.Generator) -> None:
    config = LearnerConfig()
    trajectories = synthetic_trajectories(config.buffer_capacity, events, rng)
    steps = EventSteps(trajectories, OBS_DIM, N_OBJECTIVES)
    learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, config)
    # Heads away from zero, so that the check below compares a step with a non-trivial gradient.
    torch.nn.init.normal_(learner.network.head.weight, std=0.1)
    start = copy.deepcopy(learner.state_dict())
    pairs = [w_pairs(learner, steps, rng) for _ in range(40)]
    rows = float(np.mean([len(p.rows) for p in pairs]))

    params = tuple(layer_arrays(learner.network.state_dict()))
    grads, exp_avg, exp_avg_sq = zeros_like_each(params), zeros_like_each(params), zeros_like_each(params)
    step_args = (steps.obs, steps.actions, steps.objectives)
    counter = iter(range(1, 10**9))

    def compiled_step(p: _Pairs) -> tuple[np.ndarray, float]:
        labels = np.asarray(p.target, dtype=np.float32)
        return w_step(
            params,
            grads,
            exp_avg,
            exp_avg_sq,
            *step_args,
            p.rows,
            p.segment,
            p.count,
            p.pos_a,
            p.pos_b,
            labels,
            p.n_hold,
            N_ACTIONS,
            config.learning_rate,
            next(counter),
        )

    returns, _ = compiled_step(pairs[0])
    torch_returns, _ = learner._torch_fit_step(steps, pairs[0])
    gap = relative_gap(list(params), layer_arrays(learner.network.state_dict()))
    their_grads = [
        np.array(t.grad.numpy().T if t.ndim == 2 else t.grad.numpy()) for t in learner.network.parameters()
    ]
    grad_gap = relative_gap(list(grads), their_grads)
    returns_gap = relative_gap([returns], [torch_returns])
    check("W step's R_hat", returns_gap, 1e-5)
    check("W step's parameters", gap, 1e-5)
    check("W step's gradients", grad_gap, 1e-4)

    learner.load_state_dict(copy.deepcopy(start))
    cycle = iter(range(10**9))
    torch_step = microseconds(lambda: learner._torch_fit_step(steps, pairs[next(cycle) % len(pairs)]))
    numpy_learner = WeightLearner(OBS_DIM, N_ACTIONS, N_OBJECTIVES, LearnerConfig(backend="numpy"))
    numpy_learner.load_state_dict(copy.deepcopy(start))
    numpy_step = microseconds(lambda: numpy_learner._numpy_fit_step(steps, pairs[next(cycle) % len(pairs)]))
    compiled = microseconds(lambda: compiled_step(pairs[next(cycle) % len(pairs)]))
    print(
        f"W Bradley-Terry step, {rows:,.0f} event rows on average: torch {torch_step:,.0f} us, "
        f"NumPy {numpy_step:,.0f} us, compiled {compiled:,.0f} us "
        f"(relative gaps after one step: R_hat {returns_gap:.1e}, parameters {gap:.1e}, "
        f"gradients {grad_gap:.1e})"
    )


def main() -> None:
    one_thread()
    rng = np.random.default_rng(0)
    q_case(5, 128, rng)
    q_case(1, 128, rng)
    w_case(10, rng)
    w_case(12, rng)


if __name__ == "__main__":
    main()
