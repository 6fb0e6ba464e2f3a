"""The options that reproduce the authors' public code (``critic_loss_sum``, ``actor_skip``,
``temperature_loss_scale``, ``initial_alpha="neg-e-log-dim"``) and the ``authors`` preset.

Each option is checked by its effect on the gradients of one update, against the default update on the same
inputs (float64, so that the comparisons are to rounding), and the preset by a tiny training run.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from siac.algos.siac.config import PRESETS, SIACConfig, preset
from siac.algos.siac.learner import SIACLearner, UpdateHyper, gradient_function, loss_gradients
from siac.algos.siac.losses import actor_term_included
from siac.algos.siac.networks import IntegratedNetwork
from siac.cli import main
from siac.core.types import Batch

OBS, ACT, N = 5, 2, 12
LOG_ALPHA = math.log(0.3)


def make_case(seed: int):
    torch.manual_seed(seed)
    net = IntegratedNetwork(OBS, ACT, width=16).double()
    target_net = IntegratedNetwork(OBS, ACT, width=16).double()
    with torch.no_grad():  # Q values and a policy that vary, so every term has a visible gradient
        for module in (net, target_net):
            for head in (module.mean_head, module.q1_head, module.q2_head):
                head[-1].weight.mul_(4.0)
    gen = torch.Generator().manual_seed(100 + seed)
    batch = Batch(torch.randn(N, OBS, generator=gen, dtype=torch.float64),
                  torch.rand(N, ACT, generator=gen, dtype=torch.float64) * 2 - 1,
                  torch.randn(N, generator=gen, dtype=torch.float64),
                  torch.randn(N, OBS, generator=gen, dtype=torch.float64),
                  (torch.arange(N) % 4 == 0).double())
    noise = torch.randn(2, N, ACT, generator=gen, dtype=torch.float64)
    params = {n: p.detach().clone() for n, p in net.named_parameters()}
    target_params = {n: p.detach().clone() for n, p in target_net.named_parameters()}
    return net, params, target_params, batch, noise


def gradients(hp: UpdateHyper, seed: int = 0, loss_average: float = 1.0, counts=None):
    """(parameter gradients, log-alpha gradient, terms) of one update on case ``seed``."""
    net, params, target_params, batch, noise = make_case(seed)
    log_alpha = torch.tensor(LOG_ALPHA, dtype=torch.float64)
    args = (net, params, log_alpha, target_params, torch.tensor(loss_average, dtype=torch.float64), batch,
            noise[0], noise[1], hp)
    if counts is not None:
        args += (torch.tensor(counts, dtype=torch.float64),)
    (param_grads, alpha_grad), terms = loss_gradients(*args)
    return param_grads, alpha_grad, terms


def hyper(**fields) -> UpdateHyper:
    return UpdateHyper(gamma=0.97, tau=0.5, polyak=5e-4, target_entropy=0.7, **fields)


def assert_grads_equal(a: dict, b: dict) -> None:
    assert set(a) == set(b)
    for name in a:
        assert torch.equal(a[name], b[name]), name


# -- critic_loss_sum -------------------------------------------------------------------------------------
def test_critic_loss_sum_doubles_the_critic_gradient_and_keeps_lambda():
    default_grads, default_alpha, default_terms = gradients(hyper())
    summed_grads, summed_alpha, summed_terms = gradients(hyper(critic_loss_sum=True))
    critic_grads, _, _ = gradients(hyper(reliability_override=0.0))  # the gradient of L alone
    # lambda, L-bar and the logged L are those of the average, unchanged
    for key in ("critic", "reliability", "loss_average", "actor", "temperature"):
        assert torch.equal(getattr(summed_terms, key), getattr(default_terms, key)), key
    assert 0.05 < float(default_terms.reliability) < 0.95
    # the step's gradient gains exactly one more grad L: the critic part doubles, lambda grad J stays
    for name in default_grads:
        torch.testing.assert_close(summed_grads[name] - default_grads[name], critic_grads[name],
                                   rtol=1e-9, atol=1e-12, msg=name)
    assert critic_grads["q1_head.2.weight"].abs().max() > 1e-3
    # the policy heads, which L does not reach, get the same gradient (lambda J only)
    assert torch.equal(summed_grads["mean_head.2.weight"], default_grads["mean_head.2.weight"])
    assert default_grads["mean_head.2.weight"].abs().max() > 1e-3
    assert torch.equal(summed_alpha, default_alpha)


# -- temperature_loss_scale ------------------------------------------------------------------------------
def test_temperature_scale_lambda_multiplies_the_log_alpha_gradient_by_lambda():
    default_grads, default_alpha, default_terms = gradients(hyper())
    scaled_grads, scaled_alpha, scaled_terms = gradients(hyper(temperature_loss_scale="lambda"))
    lam = float(default_terms.reliability)
    assert 0.05 < lam < 0.95 and abs(float(default_alpha)) > 1e-3
    assert float(scaled_alpha) == pytest.approx(lam * float(default_alpha), rel=1e-12)
    assert float(scaled_terms.temperature) == pytest.approx(lam * float(default_terms.temperature), rel=1e-12)
    assert torch.equal(scaled_terms.reliability, default_terms.reliability)
    assert_grads_equal(scaled_grads, default_grads)  # the temperature loss reaches log alpha alone


def test_temperature_scale_uses_the_fixed_lambda_of_a_control():
    _, default_alpha, _ = gradients(hyper(reliability_override=0.25))
    _, scaled_alpha, _ = gradients(hyper(reliability_override=0.25, temperature_loss_scale="lambda"))
    assert float(scaled_alpha) == pytest.approx(0.25 * float(default_alpha), rel=1e-12)


# -- actor_skip ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("actor_updates, phase_updates, lam, included", [
    (0, 0, 0.0, 1.0),  # the first update of a phase always trains the actor
    (1, 1, 0.0, 0.0),  # 1/2 < 1/2 is false
    (1, 1, 0.1, 1.0),  # 1/2 < 1/1.9
    (2, 2, 0.37, 0.0),  # 2/3 < 1/1.63 = 0.613 is false
    (2, 2, 0.6, 1.0),  # 2/3 < 1/1.4 = 0.714
    (5, 5, 1.0, 1.0),  # at lambda = 1 every update
])
def test_actor_term_included_hand_values(actor_updates, phase_updates, lam, included):
    value = actor_term_included(torch.tensor(float(actor_updates)), torch.tensor(float(phase_updates)),
                                torch.tensor(lam))
    assert float(value) == included


@pytest.mark.parametrize("lam, share", [(0.0, 0.5), (0.5, 1 / 1.5), (0.9, 1 / 1.1), (1.0, 1.0)])
def test_actor_term_enters_a_fraction_one_over_two_minus_lambda_of_a_phase(lam, share):
    actor_updates, phase_updates = torch.tensor(0.0), torch.tensor(0.0)
    pattern = []
    for _ in range(1000):
        included = actor_term_included(actor_updates, phase_updates, torch.tensor(lam))
        pattern.append(int(included))
        actor_updates, phase_updates = actor_updates + included, phase_updates + 1
    assert sum(pattern) / 1000 == pytest.approx(share, abs=2e-3)
    if lam == 0.0:
        assert pattern[:6] == [1, 0, 1, 0, 1, 0]


def test_a_skipped_update_has_no_actor_gradient_and_an_included_one_equals_the_default():
    skip = hyper(actor_skip="ttur", reliability_override=0.37)
    # counts (2, 2): the third update of a phase after two with J; 2/3 < 1/(2 - 0.37) is false
    skipped_grads, skipped_alpha, skipped_terms = gradients(skip, counts=(2.0, 2.0))
    included_grads, included_alpha, included_terms = gradients(skip, counts=(1.0, 2.0))
    default_grads, default_alpha, _ = gradients(hyper(reliability_override=0.37))
    critic_only_grads, critic_only_alpha, _ = gradients(hyper(reliability_override=0.0))
    assert float(skipped_terms.actor_included) == 0.0 and float(included_terms.actor_included) == 1.0
    assert_grads_equal(skipped_grads, critic_only_grads)  # L alone: no actor gradient in any parameter
    for head in ("mean_head", "log_std_head"):
        assert all(g.abs().max() == 0 for n, g in skipped_grads.items() if n.startswith(head)), head
    assert_grads_equal(included_grads, default_grads)
    assert default_grads["mean_head.2.weight"].abs().max() > 1e-3
    # the temperature loss is not skipped
    assert torch.equal(skipped_alpha, default_alpha) and torch.equal(included_alpha, default_alpha)
    assert torch.equal(critic_only_alpha, default_alpha)


def test_many_seeds_skip_each_by_its_own_counts():
    hp = hyper(actor_skip="ttur", reliability_override=0.37)
    counts = [(2.0, 2.0), (1.0, 2.0)]  # seed 0 skips, seed 1 does not
    alone = [gradients(hp, seed=s, counts=c) for s, c in enumerate(counts)]
    cases = [make_case(s) for s in range(2)]
    stack = torch.stack
    params = {n: stack([c[1][n] for c in cases]) for n in cases[0][1]}
    target_params = {n: stack([c[2][n] for c in cases]) for n in cases[0][2]}
    batch = Batch(*(stack([c[3][f] for c in cases]) for f in range(len(Batch._fields))))
    noise = stack([c[4] for c in cases])
    (param_grads, alpha_grad), terms = gradient_function(many=True)(
        cases[0][0], params, torch.full((2,), LOG_ALPHA, dtype=torch.float64), target_params,
        torch.ones(2, dtype=torch.float64), batch, noise[:, 0], noise[:, 1], hp,
        torch.tensor(counts, dtype=torch.float64))
    assert terms.actor_included.tolist() == [0.0, 1.0]
    for i, (grads, alpha, _) in enumerate(alone):
        for name in grads:
            torch.testing.assert_close(param_grads[name][i], grads[name], rtol=1e-9, atol=1e-12, msg=name)
        torch.testing.assert_close(alpha_grad[i], alpha, rtol=1e-9, atol=1e-12)


def _learner(seed: int, **hp_fields) -> SIACLearner:
    torch.manual_seed(seed)
    return SIACLearner(IntegratedNetwork(OBS, ACT, width=16), lr=1e-3, shared_lr_scale=0.5, initial_alpha=1.0,
                       hp=UpdateHyper(0.99, 0.5, 0.01, 0.5, **hp_fields))


def _float_batches(seed: int, steps: int):
    gen = torch.Generator().manual_seed(200 + seed)
    for _ in range(steps):
        yield (Batch(torch.randn(N, OBS, generator=gen), torch.rand(N, ACT, generator=gen) * 2 - 1,
                     torch.randn(N, generator=gen), torch.randn(N, OBS, generator=gen), torch.zeros(N)),
               torch.randn(2, N, ACT, generator=gen))


def test_learner_counts_the_phase_and_restarts_each_phase():
    learner = _learner(0, actor_skip="ttur", reliability_override=0.0)
    included = [float(learner.update(*inputs).actor_included) for inputs in _float_batches(0, 4)]
    assert included == [1.0, 0.0, 1.0, 0.0]
    assert learner.state.actor_counts.tolist() == [2.0, 4.0]
    saved = learner.state_dict()
    learner.begin_update_phase()
    assert learner.state.actor_counts.tolist() == [0.0, 0.0]
    learner.load_state_dict(saved)  # a resume mid-phase continues the phase's counts
    assert learner.state.actor_counts.tolist() == [2.0, 4.0]
    # the default learner keeps no counts and its checkpoints are unchanged
    default = _learner(0)
    assert default.state.actor_counts is None and "actor_counts" not in default.state_dict()


def test_a_group_with_the_skip_matches_each_seed_alone():
    options = dict(actor_skip="ttur", critic_loss_sum=True, temperature_loss_scale="lambda")
    alone = [_learner(s, **options) for s in range(2)]
    for s, learner in enumerate(alone):
        for inputs in _float_batches(s, 5):
            learner.update(*inputs)
    members = [_learner(s, **options) for s in range(2)]
    group = members[0].group(members)
    streams = [list(_float_batches(s, 5)) for s in range(2)]
    for k in range(5):
        batch = Batch(*(torch.stack([streams[s][k][0][f] for s in range(2)]) for f in range(5)))
        group.update(batch, torch.stack([streams[s][k][1] for s in range(2)]))
    group.close()
    for a, g in zip(alone, members, strict=True):
        torch.testing.assert_close(g.state.actor_counts, a.state.actor_counts)
        for name, value in a.state.params.items():
            torch.testing.assert_close(g.state.params[name], value, rtol=1e-5, atol=1e-6, msg=name)


# -- initial alpha and the preset ------------------------------------------------------------------------
def test_initial_alpha_neg_e_log_dim_is_dim_to_the_minus_e():
    config = SIACConfig(initial_alpha="neg-e-log-dim").validate()
    assert config.resolved_initial_alpha(2) == pytest.approx(2 ** -math.e) == pytest.approx(0.15196, abs=1e-5)
    assert config.resolved_initial_alpha(4) == pytest.approx(4 ** -math.e)
    assert SIACConfig().resolved_initial_alpha(2) == 1.0


def test_defaults_keep_the_paper_update_and_the_authors_preset_is_l5_plus_its_settings():
    config = SIACConfig()
    assert (config.critic_loss_sum, config.actor_skip, config.temperature_loss_scale) == (False, "never", "one")
    authors = PRESETS["authors"]
    assert all(authors[k] == v for k, v in PRESETS["l5"].items())
    config = preset("authors").validate()
    assert config.polyak == 2**-8 and config.tau == 0.005 and config.reward_scale == 0.5
    assert config.critic_loss_sum and config.actor_skip == "ttur" and config.temperature_loss_scale == "lambda"
    assert config.actor_q_source == "target" and config.initial_alpha == "neg-e-log-dim"


def test_authors_preset_trains_through_the_command_line(tmp_path):
    out = tmp_path / "run"
    assert main(["train", "--env", "Pendulum-v1", "--preset", "authors", "--total-steps", "214",
                 "--eval-every", "100", "--eval-episodes", "1", "--no-progress", "--out", str(out),
                 "--width", "16", "--warmup-steps", "64", "--round-steps", "50", "--iterations", "5",
                 "--batch-size", "16", "--buffer-size", "1024", "--helper-fit-steps", "5", "--helper-epochs", "1",
                 "--helper-hidden-sizes", "16", "16"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["total_env_steps"] == 214
    rows = (out / "progress.csv").read_text().splitlines()
    assert len(rows) >= 3  # header + two rounds (a round with the helper on takes twice T samplings)
    config = (out / "config.yaml").read_text()
    assert "actor_skip: ttur" in config and "critic_loss_sum: true" in config
