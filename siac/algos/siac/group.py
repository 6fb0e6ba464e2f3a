"""Several independent SIAC seeds trained in one process, their updates batched.

Each seed keeps everything of its own — environment, replay buffer, random streams, helper, run directory,
evaluations, checkpoints — exactly as if it ran alone; only Part II is shared: the seeds whose update
phases have the same shape (iterations left, batch size N, optimizer step count) are stacked and updated
by one vectorised call (:func:`~siac.algos.siac.learner.siac_update_many`), each drawing its minibatches
and noise from its own stream in the order it would alone. Under L5 the seeds' buffers fill at different
rates once their helpers switch at different times, so K and N differ: such seeds fall into different
groups (grouping, not masking, so no seed's update is padded or reweighted).
"""

from __future__ import annotations

from contextlib import ExitStack

import torch

from siac.core.session import TrainingSession
from siac.core.types import Batch

from .agent import PROGRESS_FIELDS, SIAC
from .learner import siac_update_many, stack_states, unstack_into


class SIACGroup:
    def __init__(self, agents: list[SIAC]):
        if not agents:
            raise ValueError("a group needs at least one agent")
        shapes = {(a.obs_dim, a.act_dim, str(a.device)) for a in agents}
        configs = {repr(a.config) for a in agents}
        if len(shapes) != 1 or len(configs) != 1:
            raise ValueError("the seeds of a group must share the environment, configuration and device")
        self.agents = agents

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
                    if agent.loop.phase == "explore" and agent.loop.env_steps < total_steps:
                        agent._explore(total_steps)
                self._update([a for a in running if a.loop.phase == "update"])
        return self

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
