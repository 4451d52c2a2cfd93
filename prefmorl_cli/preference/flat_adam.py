"""Torch's single-tensor Adam step, op for op, on one flat buffer that holds every parameter.

`torch.optim.Adam` runs its seven elementwise operations once per parameter tensor; W has six small
tensors, so a step is some forty small calls whose overhead outweighs the arithmetic. With the
parameters, gradients and moments laid out in one buffer each (every tensor a view, aligned as
torch aligns its own allocations), the same seven operations run once over all of them. CPU
elementwise kernels compute each element on its own, so every element ends bit for bit where the
per-tensor step leaves it (`tests/test_flat_adam.py` checks this against torch's step).

The optimiser stays a `torch.optim.Adam`: its per-parameter state is made of views of the flat
buffers, so its `state_dict`, checkpoints and a step taken by torch itself see the same numbers.
"""

from __future__ import annotations

import torch

_ALIGN_FLOATS = 16  # 64 bytes, torch's CPU allocation alignment: the views start where tensors would


class FlatAdam:
    """Steps `optimizer` (one param group of plain Adam) on flat buffers; see the module docstring."""

    def __init__(self, optimizer: torch.optim.Adam) -> None:
        if len(optimizer.param_groups) != 1:
            raise ValueError("FlatAdam needs an optimiser with one param group")
        group = optimizer.param_groups[0]
        for key in ("amsgrad", "maximize", "capturable", "differentiable", "decoupled_weight_decay"):
            if group.get(key):
                raise ValueError(f"FlatAdam computes plain Adam, not {key}=True")
        self.optimizer = optimizer
        self.params: list[torch.nn.Parameter] = list(group["params"])
        offsets, end = [], 0
        for param in self.params:
            offsets.append(end)
            end += -(-param.numel() // _ALIGN_FLOATS) * _ALIGN_FLOATS
        self.flat_params, self.flat_grads, self.exp_avg, self.exp_avg_sq = (
            torch.zeros(end, dtype=torch.float32) for _ in range(4)
        )

        def views(flat: torch.Tensor) -> list[torch.Tensor]:
            return [flat[o : o + p.numel()].view(p.shape) for o, p in zip(offsets, self.params, strict=True)]

        self._grad_views = views(self.flat_grads)
        self._exp_avg_views, self._exp_avg_sq_views = views(self.exp_avg), views(self.exp_avg_sq)
        with torch.no_grad():  # the parameters become their views: nothing needs those kept apart
            for param, view in zip(self.params, views(self.flat_params), strict=True):
                view.copy_(param)
                param.data = view
        self.adopt_state()

    def adopt_state(self) -> None:
        """Move the optimiser's moments into the flat buffers (after `optimizer.load_state_dict`,
        which puts fresh tensors in its state)."""
        moments = zip(self.params, self._exp_avg_views, self._exp_avg_sq_views, strict=True)
        for param, exp_avg, exp_avg_sq in moments:
            state = self.optimizer.state.get(param)
            if not state:
                continue
            for name, view in (("exp_avg", exp_avg), ("exp_avg_sq", exp_avg_sq)):
                if state[name] is not view:
                    view.copy_(state[name])
                    state[name] = view

    def _steps(self) -> list[torch.Tensor] | None:
        """Every parameter's step counter, created as torch's first step creates them; None when the
        parameters are not all at one step with a gradient (then torch's own step is taken)."""
        if any(param.grad is None for param in self.params):
            return None
        states = [self.optimizer.state[param] for param in self.params]
        if not any(states):
            for state, exp_avg, exp_avg_sq in zip(
                states, self._exp_avg_views, self._exp_avg_sq_views, strict=True
            ):
                exp_avg.zero_()
                exp_avg_sq.zero_()
                state.update(step=torch.tensor(0.0), exp_avg=exp_avg, exp_avg_sq=exp_avg_sq)
        if not all(states) or len({float(state["step"]) for state in states}) != 1:
            return None
        self.adopt_state()
        return [state["step"] for state in states]

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step of every parameter from its `.grad`, as `optimizer.step()` would take it."""
        steps = self._steps()
        if steps is None:
            self.optimizer.step()
            self.adopt_state()
            return
        group = self.optimizer.param_groups[0]
        lr, (beta1, beta2), eps, decay = group["lr"], group["betas"], group["eps"], group["weight_decay"]
        torch._foreach_copy_(self._grad_views, [param.grad for param in self.params])
        grad = self.flat_grads if decay == 0 else self.flat_grads.add(self.flat_params, alpha=decay)
        torch._foreach_add_(steps, 1)
        step = float(steps[0])
        # The single-tensor step's operations and Python-float scalars, in its order.
        self.exp_avg.lerp_(grad, 1 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
        step_size = lr / (1 - beta1**step)
        bias_correction2_sqrt = (1 - beta2**step) ** 0.5
        denom = (self.exp_avg_sq.sqrt() / bias_correction2_sqrt).add_(eps)
        self.flat_params.addcdiv_(self.exp_avg, denom, value=-step_size)
