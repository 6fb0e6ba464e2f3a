"""The update's execution options — bf16 autocast, torch.compile, CUDA — compute the default update.

Each option is checked against the eager float32 update on the same parameters, batch and noise, with a
tolerance that says what the option may change: compilation only reorders float32 arithmetic (1e-4
relative), bf16 rounds the inputs of the matrix products to 8 significant bits (about 1 % on losses and
gradient directions).
"""

from __future__ import annotations

import copy
import shutil

import pytest
import torch

from siac import SIACConfig
from siac.algos.siac.learner import (
    SIACLearner,
    UpdateHyper,
    gradient_function,
    loss_gradients,
)
from siac.algos.siac.networks import IntegratedNetwork
from siac.core.errors import ConfigError
from siac.core.nn import FullPrecisionLinear
from siac.core.types import Batch

OBS, ACT, N = 6, 2, 64
HP = UpdateHyper(gamma=0.99, tau=0.5, polyak=0.01, target_entropy=0.5)


def make_learner(seed: int = 0, width: int = 64, device: str = "cpu", **options) -> SIACLearner:
    torch.manual_seed(seed)
    net = IntegratedNetwork(OBS, ACT, width=width).to(device)
    return SIACLearner(net, lr=1e-3, shared_lr_scale=0.5, initial_alpha=1.0, hp=HP, **options)


def make_inputs(seed: int = 1, device: str = "cpu", reward_scale: float = 50.0):
    gen = torch.Generator().manual_seed(seed)
    batch = Batch(torch.randn(N, OBS, generator=gen), torch.rand(N, ACT, generator=gen) * 2 - 1,
                  reward_scale * torch.randn(N, generator=gen), torch.randn(N, OBS, generator=gen),
                  (torch.rand(N, generator=gen) < 0.1).float())
    noise = torch.randn(2, N, ACT, generator=gen)
    return Batch(*(t.to(device) for t in batch)), noise.to(device)


def gradients_of(learner: SIACLearner, fn, inputs):
    s = learner.state
    batch, noise = inputs
    return fn(learner.net, s.params, s.log_alpha, s.target_params, s.loss_average, batch, noise[0], noise[1], HP)


def flat(grads) -> torch.Tensor:
    param_grads, alpha_grad = grads
    return torch.cat([g.float().flatten() for g in param_grads.values()] + [alpha_grad.float().flatten()])


def test_full_precision_linear_stays_float32_under_autocast_and_keeps_linear_keys():
    torch.manual_seed(0)
    plain = torch.nn.Linear(8, 3)
    layer = FullPrecisionLinear(8, 3)
    layer.load_state_dict(plain.state_dict())
    x = torch.randn(4, 8)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        assert plain(x).dtype == torch.bfloat16
        out = layer(x.bfloat16())
    assert out.dtype == torch.float32
    torch.testing.assert_close(out, plain(x.bfloat16().float()))
    assert torch.equal(layer(x), plain(x))


def test_bf16_update_is_close_to_the_fp32_update():
    learner = make_learner()
    inputs = make_inputs()
    exact_grads, exact = gradients_of(learner, loss_gradients, inputs)
    bf16_grads, bf16 = gradients_of(learner, gradient_function(precision="bf16"), inputs)
    # The Q values the critic loss compares with its targets are float32 (the output layers are).
    assert bf16.q.dtype == torch.float32
    for key in ("critic", "actor", "temperature"):
        torch.testing.assert_close(getattr(bf16, key).float(), getattr(exact, key), rtol=2e-2, atol=1e-3, msg=key)
    cosine = torch.nn.functional.cosine_similarity(flat(bf16_grads), flat(exact_grads), dim=0)
    assert cosine > 0.99
    # ... and bf16 really ran: the gradients are not bit-identical.
    assert not torch.equal(flat(bf16_grads), flat(exact_grads))


def test_bf16_autocast_reaches_the_agent(tmp_path):
    from tests.algos.test_siac_agent import tiny_agent

    agent = tiny_agent(precision="bf16")
    assert agent.learner.precision == "bf16"
    agent.learn(200)
    assert agent.run.state.updates > 0
    assert all(torch.isfinite(p).all() for p in agent.net.parameters())


def test_unknown_precision_is_a_config_error():
    with pytest.raises(ConfigError, match="precision"):
        SIACConfig(precision="fp8").validate()


needs_compiler = pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None,
                                    reason="torch.compile on CPU needs a C++ compiler (g++)")


@needs_compiler
def test_compiled_update_equals_the_eager_update():
    eager, compiled = make_learner(), make_learner(compile=True)
    for step in range(3):
        inputs = make_inputs(seed=10 + step)
        terms_eager = eager.update(*inputs)
        terms_compiled = compiled.update(*inputs)
        for key in ("critic", "actor", "temperature", "loss_average"):
            torch.testing.assert_close(getattr(terms_compiled, key), getattr(terms_eager, key), rtol=1e-4,
                                       atol=1e-5, msg=key)
    for (name, x), y in zip(eager.net.state_dict().items(), compiled.net.state_dict().values(), strict=True):
        torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=name)
    torch.testing.assert_close(compiled.state.log_alpha, eager.state.log_alpha, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
@needs_compiler
def test_compiled_group_update_equals_the_eager_group_update():
    seeds = 3
    eager = [make_learner(s) for s in range(seeds)]
    compiled = [make_learner(s, compile=True) for s in range(seeds)]
    group_eager, group_compiled = eager[0].group(eager), compiled[0].group(compiled)
    for step in range(3):
        per_seed = [make_inputs(seed=100 * s + step) for s in range(seeds)]
        batch = Batch(*(torch.stack([p[0][f] for p in per_seed]) for f in range(len(Batch._fields))))
        noise = torch.stack([p[1] for p in per_seed])
        group_eager.update(batch, noise)
        group_compiled.update(batch, noise)
    group_eager.close()
    group_compiled.close()
    for a, b in zip(eager, compiled, strict=True):
        for (name, x), y in zip(a.net.state_dict().items(), b.net.state_dict().values(), strict=True):
            torch.testing.assert_close(y, x, rtol=1e-4, atol=1e-5, msg=name)


cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="the CUDA path needs a CUDA GPU")


@cuda
@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_cuda_update_equals_the_cpu_update(compile):
    torch.backends.cuda.matmul.allow_tf32 = False
    cpu = make_learner()
    gpu = make_learner(device="cuda", compile=compile)
    gpu.load_state_dict(copy.deepcopy(cpu.state_dict()))
    for step in range(3):
        terms_cpu = cpu.update(*make_inputs(seed=20 + step))
        terms_gpu = gpu.update(*make_inputs(seed=20 + step, device="cuda"))
        for key in ("critic", "actor", "loss_average"):
            torch.testing.assert_close(getattr(terms_gpu, key).cpu(), getattr(terms_cpu, key), rtol=1e-4, atol=1e-5,
                                       msg=key)
    for (name, x), y in zip(cpu.net.state_dict().items(), gpu.net.state_dict().values(), strict=True):
        torch.testing.assert_close(y.cpu(), x, rtol=1e-4, atol=1e-5, msg=name)


@cuda
@pytest.mark.parametrize("compile", [False, True], ids=["eager", "compiled"])
def test_cuda_stacked_policy_equals_the_cpu_one(compile):
    import numpy as np

    from siac import SIAC, preset
    from siac.algos.siac.learner import StackedPolicy

    torch.backends.cuda.matmul.allow_tf32 = False
    cfg = preset("l5-no-mixed", width=32)
    agents = {device: [SIAC("Pendulum-v1", cfg, seed=s, device=device, progress=False) for s in range(4)]
              for device in ("cpu", "cuda")}
    obs = np.random.default_rng(0).standard_normal((4, 3)).astype(np.float32)
    noise = torch.randn((4, 1), generator=torch.Generator().manual_seed(1))
    cpu = StackedPolicy(agents["cpu"][0].net).stack([a.learner for a in agents["cpu"]]).explore(obs, noise)
    gpu = StackedPolicy(agents["cuda"][0].net, compile=compile).stack([a.learner for a in agents["cuda"]])
    np.testing.assert_allclose(gpu.explore(obs, noise.cuda()), cpu, rtol=1e-4, atol=1e-5)
