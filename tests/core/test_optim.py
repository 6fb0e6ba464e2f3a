import pytest
import torch

from siac.core import optim
from siac.core.optim import AdamState, adam_step_


@pytest.mark.parametrize("fused", [True, False], ids=["fused-kernel", "foreach"])
def test_functional_adam_matches_torch_adam_with_groups(fused, monkeypatch):
    monkeypatch.setattr(optim, "_FUSED", fused and optim._FUSED)
    torch.manual_seed(0)
    a = [torch.randn(4, 3), torch.randn(5)]
    b = [t.clone().requires_grad_() for t in a]
    reference = torch.optim.Adam([{"params": [b[0]], "lr": 1e-2}, {"params": [b[1]], "lr": 5e-3}])
    state = AdamState.zeros_like(a, [1e-2, 5e-3])
    for step in range(5):
        grads = [torch.randn_like(t) * (step + 1) for t in a]
        for t, g in zip(b, grads, strict=True):
            t.grad = g.clone()
        reference.step()
        adam_step_(a, grads, state)
        for x, y in zip(a, b, strict=True):
            torch.testing.assert_close(x, y.detach(), rtol=1e-6, atol=1e-7)
    assert state.step == 5


def test_state_dict_round_trip():
    a = [torch.randn(3)]
    state = AdamState.zeros_like(a, [0.1])
    adam_step_(a, [torch.ones(3)], state)
    restored = AdamState.from_state_dict(state.state_dict())
    assert restored.step == 1 and restored.lrs == [0.1]
    torch.testing.assert_close(restored.exp_avg[0], state.exp_avg[0])
