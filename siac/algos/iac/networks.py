"""IAC's integrated network: SIAC's (Section III) with a deterministic action decoder.

The state encoder, action encoder, internal network and twin Q decoders are SIAC's
:class:`~siac.algos.siac.networks.IntegratedNetwork`, built with the same widths and drawing the same
initial parameters. The action decoder is SIAC's mean head, read as the action mu_phi(s) = tanh(head(x));
the log-std head is dropped from the parameters. The other parameter names are unchanged, so
``mean_head.*`` is the action decoder.
"""

from __future__ import annotations

import torch

from siac.algos.siac.networks import IntegratedNetwork


class DeterministicIntegratedNetwork(IntegratedNetwork):
    """The integrated network with mu_phi(s) = tanh(mean_head(internal(state code))) as the actor."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        # Built (and initialised) by the parent so that the other blocks draw SIAC's initial parameters; the
        # deterministic actor has no standard deviation, so the block leaves the parameters.
        del self.log_std_head

    def policy_from_code(self, state_code: torch.Tensor):
        raise TypeError("the deterministic integrated network has no Gaussian policy; use action_from_code")

    def action_from_code(self, state_code: torch.Tensor) -> torch.Tensor:
        """Actor path after the state encoder: the action in [-1, 1]."""
        return torch.tanh(self.mean_head(self.internal(self._combine(state_code, None))))

    def code_and_action(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        code = self.encode_state(obs)
        return code, self.action_from_code(code)

    def action(self, obs: torch.Tensor) -> torch.Tensor:
        return self.action_from_code(self.encode_state(obs))

    def both_paths(self, obs: torch.Tensor, action: torch.Tensor):
        """(code, (q1, q2), mu(s)) on one state code."""
        code = self.encode_state(obs)
        return code, self.q_from_code(code, action), self.action_from_code(code)
