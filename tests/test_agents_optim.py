"""FlatAdam: the fused Adam kernel called directly equals torch.optim.Adam(fused=True), bit for bit."""

import pytest
import torch

from resilbench.agents.optim import FlatAdam


def _flat(seed: int) -> torch.nn.Parameter:
    gen = torch.Generator().manual_seed(seed)
    p = torch.nn.Parameter(torch.randn(3, 48, generator=gen))
    p.grad = torch.zeros_like(p)
    return p


@pytest.mark.parametrize(("weight_decay", "grad_scale"), [(0.0, 10.0), (1e-4, 1e-3)])
def test_flat_adam_equals_torch_fused_adam(weight_decay, grad_scale):
    ours, theirs = _flat(0), _flat(0)
    flat_adam = FlatAdam(ours, lr=5e-4, weight_decay=weight_decay)
    torch_adam = torch.optim.Adam([theirs], lr=5e-4, weight_decay=weight_decay, fused=True)
    gen = torch.Generator().manual_seed(1)
    for _ in range(200):
        grad = torch.randn(3, 48, generator=gen) * grad_scale
        ours.grad.copy_(grad)
        theirs.grad.copy_(grad)
        flat_adam.step()
        torch_adam.step()
    assert torch.equal(ours, theirs)
    state = torch_adam.state[theirs]
    for name in ("step", "exp_avg", "exp_avg_sq"):
        assert torch.equal(flat_adam.state_dict()[name], state[name]), name


def test_flat_adam_state_round_trip_continues_identically():
    a, b = _flat(2), _flat(2)
    first, second = FlatAdam(a, lr=1e-3), FlatAdam(b, lr=1e-3)
    for step in range(20):
        a.grad.fill_(0.1 * step)
        first.step()
    with torch.no_grad():
        b.copy_(a)
    second.load_state_dict(first.state_dict())
    for step in range(5):
        a.grad.fill_(-0.3)
        b.grad.fill_(-0.3)
        first.step()
        second.step()
    assert torch.equal(a, b)


def test_flat_adam_needs_an_allocated_gradient():
    with pytest.raises(ValueError, match="grad"):
        FlatAdam(torch.nn.Parameter(torch.zeros(2, 16)), lr=1e-3)
