"""Several independent SIAC seeds trained in one process, their updates batched.

Each seed keeps everything of its own — environment, replay buffer, random streams, helper, run directory,
evaluations, checkpoints — exactly as if it ran alone. What is shared is the network arithmetic. In Part I the
seeds exploring a round step their environments in lockstep, and one vectorised forward pass over their
stacked parameters gives every seed its action (each from its own noise stream), so a step costs one
policy evaluation and one device-to-host copy however many seeds there are; the helpers, small networks
that are on for only some seeds, act one by one. In Part II the seeds whose update
phases have the same shape (iterations left, batch size N, optimizer step count) are stacked and updated
by one vectorised call (:func:`~siac.algos.siac.learner.siac_update_many`), each drawing its minibatches
and noise from its own stream in the order it would alone. Under L5 the seeds' buffers fill at different
rates once their helpers switch at different times, so K and N differ: such seeds fall into different
groups (grouping, not masking, so no seed's update is padded or reweighted).
"""

from __future__ import annotations

from contextlib import ExitStack

import numpy as np
import torch

from siac.core.distributions import tanh_gaussian_sample
from siac.core.session import TrainingSession
from siac.core.types import Batch

from .agent import PROGRESS_FIELDS, SIAC
from .learner import siac_update_many, stack_states, unstack_into
from .networks import evaluate


class StackedPolicy:
    """The stochastic policies of several seeds, evaluated for one observation each by one vectorised call.

    :meth:`stack` takes the seeds' current parameters (again after each update phase); ``compile=True`` wraps
    the vectorised forward pass in ``torch.compile``, which removes most of ``vmap``'s per-call overhead.
    """

    def __init__(self, net: torch.nn.Module, device: torch.device, compile: bool = False):
        self.net, self.device = net, device
        self.params: dict[str, torch.Tensor] = {}
        self._policy = torch.func.vmap(lambda p, o: evaluate(net, p, "policy", o))
        if compile:
            self._policy = torch.compile(self._policy)

    def stack(self, agents: list[SIAC]) -> StackedPolicy:
        names = agents[0].learner.state.params
        self.params = {k: torch.stack([a.learner.state.params[k] for a in agents]) for k in names}
        return self

    @torch.no_grad()
    def sample(self, obs: np.ndarray, noise: torch.Tensor) -> np.ndarray:
        """Actions in [-1, 1], shape (S, act_dim), for observations (S, obs_dim) and standard normal noise
        (S, act_dim): seed i's row is what its own policy gives for its observation and noise."""
        mean, log_std = self._policy(self.params, torch.as_tensor(obs, device=self.device)[:, None])
        return tanh_gaussian_sample(mean, log_std, noise[:, None])[0][:, 0].cpu().numpy()


class SIACGroup:
    def __init__(self, agents: list[SIAC]):
        if not agents:
            raise ValueError("a group needs at least one agent")
        shapes = {(a.obs_dim, a.act_dim, str(a.device)) for a in agents}
        configs = {repr(a.config) for a in agents}
        if len(shapes) != 1 or len(configs) != 1:
            raise ValueError("the seeds of a group must share the environment, configuration and device")
        self.agents = agents
        self.policy = StackedPolicy(agents[0].net, agents[0].device, compile=agents[0].config.compile_update)

    def learn(self, total_steps: int) -> SIACGroup:
        with ExitStack() as stack:
            for agent in self.agents:
                agent._session = stack.enter_context(TrainingSession(agent, total_steps, PROGRESS_FIELDS))
            while True:
                running = [a for a in self.agents if a.loop.env_steps < total_steps or a.loop.phase == "update"]
                if not running:
                    break
                for agent in running:
                    if agent.loop.phase == "warmup":
                        agent._warmup(total_steps)
                self._explore([a for a in running if a.loop.phase == "explore" and a.loop.env_steps < total_steps],
                              total_steps)
                self._update([a for a in running if a.loop.phase == "update"])
        return self

    def _explore(self, agents: list[SIAC], total_steps: int) -> None:
        """Part I for every exploring seed at once: rounds run step by step side by side, each seed's
        action drawn exactly as :meth:`SIAC._explore` draws it (its round ends when its own T steps are done)."""
        if len(agents) <= 1:
            for agent in agents:
                agent._explore(total_steps)
            return
        for agent in agents:
            agent._begin_round(total_steps)
        # The policies do not change during Part I, so their parameters are stacked once per round.
        policy = self.policy.stack(agents)
        device, obs_dim, act_dim = policy.device, agents[0].obs_dim, agents[0].act_dim
        idle = torch.zeros((1, act_dim), device=device)
        while True:
            active = [i for i, a in enumerate(agents) if a.loop.round_step < a.loop.round_length]
            if not active:
                break
            # A seed whose round is over keeps zeros: reading its observation could start its next episode.
            obs = np.zeros((len(agents), obs_dim), dtype=np.float32)
            noise = [idle] * len(agents)
            for i in active:
                obs[i] = agents[i].runner.current_obs()
                noise[i] = torch.randn((1, act_dim), generator=agents[i].act_generator, device=device)
            actions = policy.sample(obs, torch.cat(noise))
            for i in active:
                agents[i]._explore_step(actions[i], total_steps)
        for agent in agents:
            agent._end_exploration()

    def _update(self, agents: list[SIAC]) -> None:
        groups: dict[tuple[int, int, int], list[SIAC]] = {}
        for agent in agents:
            key = (agent.loop.iterations - agent.loop.round_update, agent.loop.batch_size,
                   agent.learner.state.optimizer.step)
            groups.setdefault(key, []).append(agent)
        for (remaining, _, _), members in groups.items():
            if len(members) == 1:
                members[0]._update_phase()
                continue
            stacked = stack_states([a.learner.state for a in members])
            net, hp = members[0].net, members[0].learner.hp
            gradients = members[0].learner.gradients_many()
            try:
                for _ in range(remaining):
                    inputs = [a._update_inputs() for a in members]
                    batch = Batch(*(torch.stack([x[0][f] for x in inputs]) for f in range(len(Batch._fields))))
                    noise_next = torch.stack([x[1] for x in inputs])
                    noise_pi = torch.stack([x[2] for x in inputs])
                    terms = siac_update_many(net, stacked, batch, noise_next, noise_pi, hp, gradients)
                    for i, agent in enumerate(members):
                        agent._record_update({k: v[i] for k, v in terms.items()})
                    for agent in members:
                        agent._session.check_interrupt()
            finally:
                # Also on Ctrl-C: each seed's checkpoint must hold the parameters its counters describe.
                unstack_into(stacked, [a.learner.state for a in members])
            for agent in members:
                agent._finish_update_phase()
