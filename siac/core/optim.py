"""A functional Adam: the optimizer state is plain data, and one step is a function of
(parameters, gradients, state, learning rates).

It computes exactly what ``torch.optim.Adam`` (default settings, no weight decay, no amsgrad) computes,
with per-parameter learning rates standing in for parameter groups. Keeping the state explicit lets a
learner's whole update be written as a function of its inputs, and lets parameters stacked across seeds
share one step (every operation is elementwise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch


@dataclass
class AdamState:
    """First and second moment estimates, one tensor per parameter, and the step count."""

    exp_avg: list[torch.Tensor]
    exp_avg_sq: list[torch.Tensor]
    step: int = 0
    betas: tuple[float, float] = (0.9, 0.999)
    eps: float = 1e-8
    lrs: list[float] = field(default_factory=list)

    @classmethod
    def zeros_like(cls, params: list[torch.Tensor], lrs: list[float]) -> AdamState:
        if len(params) != len(lrs):
            raise ValueError("one learning rate per parameter tensor is needed")
        return cls(
            exp_avg=[torch.zeros_like(p) for p in params],
            exp_avg_sq=[torch.zeros_like(p) for p in params],
            lrs=list(lrs),
        )

    def state_dict(self) -> dict:
        return {"exp_avg": self.exp_avg, "exp_avg_sq": self.exp_avg_sq, "step": self.step,
                "betas": self.betas, "eps": self.eps, "lrs": self.lrs}

    @classmethod
    def from_state_dict(cls, state: dict) -> AdamState:
        return cls(exp_avg=list(state["exp_avg"]), exp_avg_sq=list(state["exp_avg_sq"]), step=int(state["step"]),
                   betas=tuple(state["betas"]), eps=float(state["eps"]), lrs=list(state["lrs"]))


#: PyTorch's fused Adam kernel (CPU and CUDA), used by :func:`adam_step_` where it exists.
_FUSED = hasattr(torch, "_fused_adam_")


def adam_step_(params: list[torch.Tensor], grads: list[torch.Tensor], state: AdamState) -> None:
    """One Adam step, in place on ``params`` and ``state`` (Kingma and Ba, Algorithm 1).

    Parameters with equal learning rates are stepped together by PyTorch's fused Adam kernel (the one
    ``torch.optim.Adam(fused=True)`` uses): one pass over each tensor instead of one per elementwise
    operation, which matters because the step touches every parameter. Where that kernel is missing, the
    same arithmetic runs as ``torch._foreach_*`` operations. No device value is read on the host.
    """
    state.step += 1
    by_lr: dict[float, list[int]] = {}
    for i, lr in enumerate(state.lrs):
        by_lr.setdefault(lr, []).append(i)
    if _FUSED and params and params[0].device.type in ("cpu", "cuda"):
        step = torch.tensor(float(state.step), device=params[0].device)
        for lr, idx in by_lr.items():
            torch._fused_adam_(
                [params[i] for i in idx], [grads[i] for i in idx], [state.exp_avg[i] for i in idx],
                [state.exp_avg_sq[i] for i in idx], [], [step] * len(idx), lr=lr, beta1=state.betas[0],
                beta2=state.betas[1], weight_decay=0.0, eps=state.eps, amsgrad=False, maximize=False)
        return
    _foreach_adam_step_(params, grads, state, by_lr)


def _foreach_adam_step_(params, grads, state: AdamState, by_lr: dict[float, list[int]]) -> None:
    beta1, beta2 = state.betas
    bias1 = 1.0 - beta1**state.step
    bias2_sqrt = (1.0 - beta2**state.step) ** 0.5
    torch._foreach_lerp_(state.exp_avg, grads, 1.0 - beta1)
    torch._foreach_mul_(state.exp_avg_sq, beta2)
    torch._foreach_addcmul_(state.exp_avg_sq, grads, grads, 1.0 - beta2)
    denom = torch._foreach_sqrt(state.exp_avg_sq)
    torch._foreach_div_(denom, bias2_sqrt)
    torch._foreach_add_(denom, state.eps)
    for lr, idx in by_lr.items():
        torch._foreach_addcdiv_(
            [params[i] for i in idx], [state.exp_avg[i] for i in idx], [denom[i] for i in idx], -lr / bias1
        )
