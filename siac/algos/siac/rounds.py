"""What SIAC adds to the shared off-policy loop's rounds (Algorithm 1).

* After the warm-up (line 4): the exploration reward R and its best value R* start at the warm-up's mean
  per-step reward.
* Part I (lines 8-17): while the mixed-exploration helper is enabled it starts each round from SIAC's initial
  state and steps beside SIAC, its transitions going into the shared buffer and its own D_on; a round with
  the helper on spends at most half of the remaining budget on SIAC's own steps.
* End of exploration (lines 18-27): R from SIAC's own steps, the helper switch, R* and phi*, and the
  growth schedule's K and N.
* After Part II (lines 37-38): the helper's PPO epochs over D_on.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from siac.core.errors import NonFiniteLossError
from siac.core.offpolicy import OffPolicyRun, RoundHooks

from .config import SIACConfig
from .helper import MixedExplorationHelper, helper_switch
from .learner import SIACLearner
from .schedule import growth_schedule


class SIACRounds(RoundHooks):
    def __init__(self, config: SIACConfig, learner: SIACLearner, helper: MixedExplorationHelper | None,
                 helper_generator: torch.Generator):
        self.config, self.learner, self.helper, self.helper_generator = config, learner, helper, helper_generator
        # phi* of Algorithm 1: the parameters that produced the best exploration reward so far.
        self.best_params = {k: v.clone() for k, v in learner.net.state_dict().items()}
        self.exploration_reward = 0.0  # R, line 18
        self.best_exploration_reward = 0.0  # R*
        self.rho = 1.0
        self.low_reliability_rounds = 0
        self.round_helper_steps = 0  # the helper's samplings in this round
        self.helper_update_due = False
        self.helper_terms: dict[str, float] = {}

    @property
    def helping(self) -> bool:
        return self.helper is not None and self.helper.enabled

    def end_warmup(self, run: OffPolicyRun, mean_reward: float) -> None:
        self.exploration_reward = self.best_exploration_reward = mean_reward

    def begin_round(self, run: OffPolicyRun, total_steps: int) -> None:
        """Line 8's T, shared with the helper's steps while it is on, and line 10."""
        self.round_helper_steps = 0
        if not self.helping:
            return
        state = run.state
        state.round_length = min(run.settings.round_steps, (total_steps - state.env_steps + 1) // 2)
        # Line 10: empty D_on; the helper starts from SIAC's initial state s_1 (the same reset seed).
        run.runner.current_obs()
        self.helper.start_round(run.runner.episode_reset_seed)
        self.helper.rounds_enabled += 1

    def after_step(self, run: OffPolicyRun, total_steps: int) -> None:
        if self.helping and run.state.env_steps < total_steps:
            # Lines 15-17: the helper's transition goes into the shared buffer and into D_on.
            run.store(self.helper.step(self.helper_generator))
            self.round_helper_steps += 1

    def end_exploration(self, run: OffPolicyRun) -> tuple[int, int]:
        """Lines 18-25 after the round's T steps, then line 27's schedule for Part II."""
        cfg, state, helper = self.config, run.state, self.helper
        helping = self.helping
        # Line 18: R <- kappa * (mean per-step reward of SIAC's own steps) + (1 - kappa) * R.
        round_mean = state.round_reward_sum / max(state.round_length, 1)
        self.exploration_reward = cfg.kappa * round_mean + (1.0 - cfg.kappa) * self.exploration_reward
        decision = helper_switch(helping, self.exploration_reward, self.best_exploration_reward)
        if decision.update_best:
            # Lines 23-25 (else-branch): R* <- R, phi* <- phi, the parameters that produced this round.
            self.best_exploration_reward = self.exploration_reward
            self.best_params = {k: v.clone() for k, v in self.learner.net.state_dict().items()}
        self.helper_update_due = False
        if helper is not None:
            if decision.fit:  # line 21, on the disabled -> enabled switch only
                helper.fit(self.learner.net, self.best_params, self.learner.alpha, run.buffer, self.helper_generator)
            if not decision.enable:
                helper.on_policy_buffer.clear()
            # Line 37: the helper learns in Part II of a round it explored in and stays enabled for.
            self.helper_update_due = helping and decision.enable
            helper.enabled = decision.enable
        self.learner.begin_update_phase()
        # Line 27: rho, K and N from the buffer fill, once per round.
        self.rho, iterations, batch_size = growth_schedule(
            len(run.buffer), run.buffer.capacity, cfg.iterations, cfg.batch_size, cfg.batch_growth)
        return iterations, batch_size

    def after_updates(self, run: OffPolicyRun) -> None:
        self.helper_terms = {}
        if self.helper is not None and self.helper_update_due:
            # Lines 37-38, once per round after SIAC's K iterations: PPO epochs over D_on.
            self.helper_terms = self.helper.update(self.helper_generator, run.state.batch_size)
            self.helper_update_due = False

    def check_metrics(self, run: OffPolicyRun, means: dict[str, float]) -> None:
        if any(not math.isfinite(v) for v in means.values()):
            state = run.state
            raise NonFiniteLossError(
                f"a loss became non-finite in round {state.rounds} (env step {state.env_steps}, update "
                f"{state.updates}): round means {means}; lambda={self.learner.reliability:.3g}, "
                f"alpha={self.learner.alpha:.3g}. The last good checkpoint is kept."
            )

    def round_row(self, run: OffPolicyRun, means: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        cfg, learner, state = self.config, self.learner, run.state
        reliability = learner.reliability
        low = reliability < cfg.lambda_warn_threshold
        self.low_reliability_rounds = self.low_reliability_rounds + 1 if low else 0
        if self.low_reliability_rounds == cfg.lambda_warn_rounds:
            run.session.write(
                f"warning: the critic reliability lambda has stayed below {cfg.lambda_warn_threshold} for "
                f"{cfg.lambda_warn_rounds} rounds (L-bar = {float(learner.state.loss_average):.3g}), so "
                "the actor is barely being trained. The smooth-L1 critic loss scales with the rewards: try a "
                "smaller --reward-scale (see docs/usage.md, 'When lambda stays near 0')."
            )
        row = {
            "critic_loss": means.get("critic"), "actor_objective": means.get("actor"),
            "reliability": reliability, "reliability_mean": means.get("reliability"),
            "loss_average": float(learner.state.loss_average),
            "alpha": learner.alpha, "entropy": means.get("entropy"), "q_mean": means.get("q"), "rho": self.rho,
            "round_reward": state.round_reward_sum / max(state.round_length, 1),
            "exploration_reward": self.exploration_reward,
            "best_exploration_reward": self.best_exploration_reward,
        }
        shown = {"lam": f"{reliability:.3f}", "alpha": f"{learner.alpha:.3f}"}
        helper = self.helper
        if helper is not None:
            row.update({"helper_enabled": int(helper.enabled), "siac_samples": state.env_steps - helper.samples,
                        "helper_round_samples": self.round_helper_steps,
                        "helper_samples": helper.samples, "helper_fit_kl": helper.last_fit.get("fit_kl"),
                        "helper_policy_loss": self.helper_terms.get("policy"),
                        "helper_approx_kl": self.helper_terms.get("approx_kl")})
            shown["helper"] = "on" if helper.enabled else "off"
        return row, shown

    def state_dict(self) -> dict:
        return {
            "best_params": self.best_params, "exploration_reward": self.exploration_reward,
            "best_exploration_reward": self.best_exploration_reward, "rho": self.rho,
            "low_reliability_rounds": self.low_reliability_rounds, "round_helper_steps": self.round_helper_steps,
            "helper_update_due": self.helper_update_due,
            "helper": None if self.helper is None else self.helper.state_dict(),
            "helper_rng": self.helper_generator.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        device = next(iter(self.best_params.values())).device
        self.best_params = {k: v.to(device) for k, v in state["best_params"].items()}
        self.exploration_reward = float(state["exploration_reward"])
        self.best_exploration_reward = float(state["best_exploration_reward"])
        self.rho = float(state["rho"])
        self.low_reliability_rounds = int(state["low_reliability_rounds"])
        self.round_helper_steps = int(state["round_helper_steps"])
        self.helper_update_due = bool(state["helper_update_due"])
        if self.helper is not None and state["helper"] is not None:
            self.helper.load_state_dict(state["helper"])
        self.helper_generator.set_state(state["helper_rng"])
