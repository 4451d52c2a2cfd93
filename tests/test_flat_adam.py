"""FlatAdam takes torch's single-tensor Adam steps bit for bit, on flat buffers."""

from __future__ import annotations

import io

import pytest
import torch

from prefmorl_cli.preference.flat_adam import FlatAdam


def _network(seed: int, hidden: tuple[int, ...]) -> torch.nn.Sequential:
    torch.manual_seed(seed)
    layers: list[torch.nn.Module] = []
    width = 10
    for size in hidden:
        layers += [torch.nn.Linear(width, size), torch.nn.ReLU()]
        width = size
    return torch.nn.Sequential(*layers, torch.nn.Linear(width, 12))


def _pair(hidden: tuple[int, ...], weight_decay: float) -> tuple[list, torch.optim.Adam, list, FlatAdam]:
    """Two copies of one network: one stepped by torch's single-tensor Adam, one by FlatAdam."""
    reference, flat = _network(0, hidden), _network(0, hidden)
    torch_adam = torch.optim.Adam(reference.parameters(), lr=1e-3, weight_decay=weight_decay, foreach=False)
    flat_adam = FlatAdam(torch.optim.Adam(flat.parameters(), lr=1e-3, weight_decay=weight_decay))
    return list(reference.parameters()), torch_adam, list(flat.parameters()), flat_adam


def _set_grads(params: list, grads: list[torch.Tensor]) -> None:
    for param, grad in zip(params, grads, strict=True):
        param.grad = grad.clone()


@pytest.mark.parametrize("hidden", [(64, 64), (5, 7)])
@pytest.mark.parametrize("weight_decay", [0.0, 0.01])
def test_flat_steps_equal_torch_single_tensor_steps_bit_for_bit(hidden, weight_decay) -> None:
    # (5, 7) gives tensors of 50, 5, 35, 7, 84 and 12 elements: views that start mid-buffer and
    # lengths that end inside a SIMD vector, where a kernel's tail loop would differ if it could.
    reference, torch_adam, flat, flat_adam = _pair(hidden, weight_decay)
    generator = torch.Generator().manual_seed(1)
    for step in range(300):
        # Gradients from 1e-4 to 1e2 reach both Adam's eps-dominated and moment-dominated regimes.
        grads = [torch.randn(p.shape, generator=generator) * 10.0 ** (step % 7 - 4) for p in reference]
        _set_grads(reference, grads)
        _set_grads(flat, grads)
        torch_adam.step()
        flat_adam.step()
    for a, b in zip(reference, flat, strict=True):
        assert torch.equal(a, b)
    for a, b in zip(torch_adam.state.values(), flat_adam.optimizer.state.values(), strict=True):
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(a[name], b[name]), name


def test_a_checkpoint_of_a_flat_optimiser_continues_as_torch_would() -> None:
    reference, torch_adam, flat, flat_adam = _pair((64, 64), 0.0)
    generator = torch.Generator().manual_seed(2)
    grads = [[torch.randn(p.shape, generator=generator) for p in reference] for _ in range(20)]
    for g in grads[:10]:
        _set_grads(flat, g)
        flat_adam.step()
    buffer = io.BytesIO()
    torch.save({"params": [p.detach() for p in flat], "optimizer": flat_adam.optimizer.state_dict()}, buffer)
    # Resumed twice: once under torch's own step, once under a fresh FlatAdam, each from its own
    # load (torch's optimiser adopts the loaded tensors as its state and steps them in place).
    resumed = []
    for use_flat in (False, True):
        buffer.seek(0)
        saved = torch.load(buffer, weights_only=True)
        network = _network(5, (64, 64))
        with torch.no_grad():
            for param, value in zip(network.parameters(), saved["params"], strict=True):
                param.copy_(value)
        optimizer = torch.optim.Adam(network.parameters(), lr=1e-3, foreach=False)
        stepper = FlatAdam(optimizer) if use_flat else None
        optimizer.load_state_dict(saved["optimizer"])
        if stepper is not None:
            stepper.adopt_state()
        for g in grads[10:]:
            _set_grads(list(network.parameters()), g)
            (stepper or optimizer).step()
        resumed.append(list(network.parameters()))
    for g in grads[10:]:
        _set_grads(flat, g)
        flat_adam.step()
    for a, b, c in zip(*resumed, flat, strict=True):
        assert torch.equal(a, b) and torch.equal(b, c)


def test_a_parameter_without_gradient_gets_torchs_own_step() -> None:
    reference, torch_adam, flat, flat_adam = _pair((64, 64), 0.0)
    generator = torch.Generator().manual_seed(3)
    for step in range(6):
        grads = [torch.randn(p.shape, generator=generator) for p in reference]
        _set_grads(reference, grads)
        _set_grads(flat, grads)
        if step == 3:  # torch's Adam skips a parameter without a gradient; so must this
            reference[0].grad = None
            flat[0].grad = None
        torch_adam.step()
        flat_adam.step()
    for a, b in zip(reference, flat, strict=True):
        assert torch.equal(a, b)


def test_flat_adam_refuses_adam_variants_it_does_not_compute() -> None:
    network = _network(0, (8,))
    with pytest.raises(ValueError, match="amsgrad"):
        FlatAdam(torch.optim.Adam(network.parameters(), amsgrad=True))
