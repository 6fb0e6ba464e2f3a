"""The off-policy training loop that every off-policy algorithm of the project runs on.

A run is a sequence of rounds after a random warm-up: T exploration steps, then K updates on minibatches of
N (T = K = 1 is ordinary SAC or TD3; SIAC's Algorithm 1 uses T = K = 1000 and grows K and N). The loop
knows no algorithm. It drives

* an :class:`OffPolicyLearner`: acts on observations given standard normal noise, draws the noise of one
  update, updates on a batch, saves and loads its state; and, when its update is a pure function of its
  state, a :class:`LearnerGroup` that updates several seeds' learners in one vectorised call;
* a :class:`RoundHooks`: what an algorithm adds at the seams of a round (SIAC's exploration reward R, R*,
  phi*, growth schedule and mixed-exploration helper); the defaults are a constant K and N.

Its position (warm-up, exploring, updating; the step or update index inside the round) is part of every
checkpoint, so a checkpoint can be taken anywhere and a resumed run carries on from exactly there. The
only thing that cannot be restored is the simulator's internal state: a resumed run starts a fresh
episode (the transition before the cut was stored as non-terminal, so it bootstraps).

:func:`train_runs` trains one seed, or several seeds of one configuration in one process: their
exploration steps run in lockstep with one vectorised acting pass, and the seeds whose update phases have
the same shape are updated together, each drawing its minibatches and noise from its own streams in the
order it would alone (grouping, not masking, so no seed's update is padded or reweighted).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np
import torch

from . import faults
from .buffer import ReplayBuffer
from .checkpoint import decode_numpy_rng_state, encode_numpy_rng_state
from .errors import NonFiniteLossError, NonFiniteStateError
from .loop import EnvRunner, Transition
from .types import Batch

#: A round's metrics as 0-d tensors, summed over its updates by the loop.
Metrics = dict[str, torch.Tensor]


class OffPolicyLearner(Protocol):
    """What the loop needs of a learner. It never steps an environment and draws no random numbers of its
    own: the loop passes the noise, drawn from the seed's streams."""

    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Exploration actions in [-1, 1], shape (n, act_dim), for observations (n, ...) in the replay
        buffer's dtype (uint8 images unconverted) and standard normal noise (n, act_dim)."""
        ...

    def update_noise(self, batch_size: int, generator: torch.Generator) -> torch.Tensor:
        """The standard normal noise one update of ``batch_size`` consumes, drawn from ``generator``."""
        ...

    def update(self, batch: Batch, noise: torch.Tensor) -> Any:
        """One update on ``batch``; returns the update's loss terms."""
        ...

    def metrics(self, terms: Any) -> Metrics:
        """The per-update quantities a round averages (0-d tensors), from :meth:`update`'s terms."""
        ...

    def group_key(self) -> Any:
        """Learners with equal keys (and equal update shapes) can be updated together by a group."""
        ...

    def group(self, learners: Sequence[OffPolicyLearner]) -> LearnerGroup | None:
        """A batched update of ``learners`` (this one among them), or None to update them one by one."""
        ...

    def group_actor(self) -> GroupActor | None:
        """A vectorised acting pass for several seeds of this configuration, or None to act one by one."""
        ...

    def state_dict(self) -> dict: ...
    def load_state_dict(self, state: dict) -> None: ...


class LearnerGroup(Protocol):
    """Several seeds' learners updated by one vectorised call; every tensor has a leading seed dimension."""

    def update(self, batch: Batch, noise: torch.Tensor) -> list[Any]:
        """One update of every member; returns each member's terms."""
        ...

    def close(self) -> None:
        """Write each member's state back into its learner (also after an exception)."""
        ...


class GroupActor(Protocol):
    def stack(self, learners: Sequence[OffPolicyLearner]) -> GroupActor:
        """Take the members' current parameters (again after each update phase)."""
        ...

    def explore(self, obs: np.ndarray, noise: torch.Tensor) -> np.ndarray:
        """Row i: what member i's :meth:`OffPolicyLearner.explore` gives for its observation and noise."""
        ...


class StackedActor:
    """A :class:`GroupActor` for learners whose exploration is a function of their parameters: several seeds'
    actions by one vectorised call of ``explore_fn(params, obs, noise)`` over the parameters ``params_of``
    gives each learner, stacked (``compile=True`` removes most of ``vmap``'s per-call overhead)."""

    def __init__(self, explore_fn: Callable, params_of: Callable[[Any], dict[str, torch.Tensor]],
                 compile: bool = False):
        self.params_of = params_of
        self.params: dict[str, torch.Tensor] = {}
        self._explore = torch.func.vmap(explore_fn)
        if compile:
            self._explore = torch.compile(self._explore)

    def stack(self, learners: list) -> StackedActor:
        own = [self.params_of(learner) for learner in learners]
        self.params = {k: torch.stack([p[k] for p in own]) for k in own[0]}
        return self

    @torch.no_grad()
    def explore(self, obs: np.ndarray, noise: torch.Tensor) -> np.ndarray:
        obs_t = torch.as_tensor(obs, device=noise.device)[:, None]
        return self._explore(self.params, obs_t, noise[:, None])[:, 0].cpu().numpy()


@dataclass(frozen=True)
class LoopSettings:
    """The round structure. K and N are the defaults a :class:`RoundHooks` may change each round."""

    warmup_steps: int
    round_steps: int  # T
    iterations: int  # K
    batch_size: int  # N
    reward_scale: float = 1.0
    reset_each_round: bool = False
    log_every: int = 1  # a progress row at the end of the first round this many samplings after the last row,
    # and at the end of the last round


@dataclass
class LoopState:
    """Where the loop stands. Plain numbers, saved with every checkpoint."""

    env_steps: int = 0  # environment samplings: warm-up included, evaluation excluded
    updates: int = 0
    rounds: int = 0
    phase: str = "warmup"  # warmup -> (explore -> update)*
    warmup_reward_sum: float = 0.0
    round_step: int = 0
    round_length: int = 0  # T, or fewer in a last round cut by the step budget
    round_reward_sum: float = 0.0
    round_update: int = 0
    iterations: int = 0  # K of this round
    batch_size: int = 0  # N of this round
    logged_at: int = 0  # env_steps of the last progress row
    metric_updates: int = 0  # updates summed into the metrics since that row


class RoundHooks:
    """An algorithm's additions at the seams of a round. The defaults: nothing, and a constant K and N."""

    def end_warmup(self, run: OffPolicyRun, mean_reward: float) -> None:
        """After the warm-up, with its mean per-step reward."""

    def begin_round(self, run: OffPolicyRun, total_steps: int) -> None:
        """At a round's first step, after the loop set its length (the hook may shorten it)."""

    def after_step(self, run: OffPolicyRun, total_steps: int) -> None:
        """After each of the learner's exploration steps (a second actor may step beside it)."""

    def end_exploration(self, run: OffPolicyRun) -> tuple[int, int]:
        """After the round's exploration steps; returns (K, N) of its update phase."""
        return run.settings.iterations, run.settings.batch_size

    def after_updates(self, run: OffPolicyRun) -> None:
        """After the round's K updates, before its progress row."""

    def check_metrics(self, run: OffPolicyRun, means: dict[str, float]) -> None:
        """Raise :class:`NonFiniteLossError` if the round's means show a diverged update."""
        if any(not math.isfinite(v) for v in means.values()):
            raise NonFiniteLossError(
                f"a loss became non-finite in round {run.state.rounds} (env step {run.state.env_steps}, update "
                f"{run.state.updates}): round means {means}. The last good checkpoint is kept.")

    def round_row(self, run: OffPolicyRun, means: dict[str, float]) -> tuple[dict[str, Any], dict[str, Any]]:
        """The algorithm's columns of the progress row, and what the progress bar shows."""
        return dict(means), {}

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass


class Session(Protocol):
    """What the loop reports to (a :class:`~siac.core.session.TrainingSession`)."""

    total_steps: int

    def advance(self, steps: int = 1) -> None: ...
    def check_interrupt(self) -> None: ...
    def round_rate(self) -> tuple[float, float]: ...
    def end_round(self, row: dict[str, Any] | None, **postfix: Any) -> None: ...
    def write(self, message: str) -> None: ...
    def kept_checkpoint(self, accept: Callable[[dict[str, Any]], bool]) -> Any: ...
    def go_back_to(self, loaded: Any, reason: str) -> None: ...


@dataclass
class OffPolicyRun:
    """One seed's training: its environment runner, replay buffer, learner, hooks and random streams.

    ``act_generator`` draws the exploration noise, ``update_generator`` the minibatches and the update
    noise, ``warmup_rng`` the warm-up's uniform actions.
    """

    runner: EnvRunner
    buffer: ReplayBuffer
    learner: OffPolicyLearner
    settings: LoopSettings
    act_generator: torch.Generator
    update_generator: torch.Generator
    warmup_rng: np.random.Generator
    act_dim: int
    hooks: RoundHooks = field(default_factory=RoundHooks)
    state: LoopState = field(default_factory=LoopState)
    session: Session | None = None
    metric_sums: Metrics = field(default_factory=dict)

    @property
    def device(self) -> torch.device:
        return self.buffer.device

    def running(self, total_steps: int) -> bool:
        """Whether the run has work left before ``total_steps`` (a started update phase is finished)."""
        return self.state.env_steps < total_steps or self.state.phase == "update"

    # -- Part I: acting ------------------------------------------------------------------------------
    def store(self, transition: Transition) -> None:
        """Add a transition to the replay buffer (rewards scaled) and count its sampling. Nothing non-finite
        enters the buffer: the runner checked the observations and the reward, this checks the action and the
        scaled reward."""
        reward = transition.reward * self.settings.reward_scale
        if not (math.isfinite(reward) and np.isfinite(transition.action).all()):
            raise NonFiniteStateError(
                f"a non-finite {'reward' if not math.isfinite(reward) else 'action'} would enter the replay buffer "
                f"at env step {self.state.env_steps + 1} (episode {self.runner.episodes_started}, step "
                f"{self.runner.episode_step} of it): action {transition.action.tolist()}, reward {reward}. "
                f"The last good checkpoint is kept.")
        self.buffer.add(transition.obs, transition.action, reward,
                        transition.next_obs, transition.terminated)
        self.state.env_steps += 1
        self.session.advance(1)

    def warmup(self, total_steps: int) -> None:
        """Uniform random actions fill the buffer before training (SIAC: Appendix A, Algorithm 1 line 4)."""
        state, steps = self.state, self.settings.warmup_steps
        while state.env_steps < min(steps, total_steps):
            faults.point("warmup", state.env_steps)
            action = self.warmup_rng.uniform(-1.0, 1.0, size=self.act_dim).astype(np.float32)
            transition = self.runner.step(action)
            state.warmup_reward_sum += transition.reward
            self.store(transition)
        if state.env_steps >= steps:
            state.phase = "explore"
            self.hooks.end_warmup(self, state.warmup_reward_sum / steps)

    def begin_round(self, total_steps: int) -> None:
        """A round's start (a no-op when resuming mid-round): its length T, cut by the budget."""
        state = self.state
        if state.round_step != 0:
            return
        state.round_length = min(self.settings.round_steps, total_steps - state.env_steps)
        state.round_reward_sum = 0.0
        if self.settings.reset_each_round:
            self.runner.reset()
        self.hooks.begin_round(self, total_steps)

    def exploration_noise(self) -> torch.Tensor:
        """Standard normal noise for one action, from this seed's acting stream."""
        return torch.randn((1, self.act_dim), generator=self.act_generator, device=self.device)

    @torch.no_grad()
    def act(self) -> np.ndarray:
        """The learner's exploration action for the current observation."""
        obs = torch.as_tensor(self.runner.current_obs()[None], dtype=self.buffer.obs_spec.torch_dtype,
                              device=self.device)
        return self.learner.explore(obs, self.exploration_noise()).cpu().numpy()[0]

    def explore_step(self, action: np.ndarray, total_steps: int) -> None:
        """One exploration step with ``action`` (from this seed's acting stream), then the hook's."""
        state = self.state
        faults.point("explore", state.env_steps)
        if not np.all(np.isfinite(action)):
            raise NonFiniteLossError(
                f"the policy produced a non-finite action at env step {state.env_steps + 1} (episode "
                f"{self.runner.episodes_started}, round {state.rounds + 1}): {np.asarray(action).tolist()}. The last "
                f"good checkpoint is kept.")
        transition = self.runner.step(action)
        state.round_reward_sum += transition.reward
        state.round_step += 1
        self.store(transition)
        self.hooks.after_step(self, total_steps)

    def explore(self, total_steps: int) -> None:
        """A round's exploration steps, one seed alone."""
        self.begin_round(total_steps)
        while self.state.round_step < self.state.round_length:
            self.explore_step(self.act(), total_steps)
        self.end_exploration()

    def end_exploration(self) -> None:
        state = self.state
        state.iterations, state.batch_size = self.hooks.end_exploration(self)
        state.round_update = 0
        state.phase = "update"

    # -- Part II: updates ----------------------------------------------------------------------------
    def update_inputs(self) -> tuple[Batch, torch.Tensor]:
        """A minibatch of N from the replay buffer, then the update's noise, both from this seed's stream."""
        batch = self.buffer.sample(self.state.batch_size, self.update_generator)
        return batch, self.learner.update_noise(self.state.batch_size, self.update_generator)

    def record_update(self, terms: Any) -> None:
        faults.point("update", self.state.env_steps)
        sums = self.metric_sums
        for key, value in self.learner.metrics(terms).items():
            sums[key] = sums[key] + value if key in sums else value
        self.state.round_update += 1
        self.state.updates += 1
        self.state.metric_updates += 1

    def update_phase(self) -> None:
        """The round's K updates, one seed alone; then the end of the round."""
        while self.state.round_update < self.state.iterations:
            self.record_update(self.learner.update(*self.update_inputs()))
            self.session.check_interrupt()
        self.end_round()

    def end_round(self) -> None:
        state, hooks, session = self.state, self.hooks, self.session
        hooks.after_updates(self)
        state.rounds += 1
        state.phase, state.round_step, state.round_update = "explore", 0, 0
        count = state.metric_updates
        means = {k: float(v) / count for k, v in self.metric_sums.items()} if count else {}
        # Every round, logged or not, so that no checkpoint follows a diverged update.
        hooks.check_metrics(self, means)
        if state.env_steps - state.logged_at < self.settings.log_every and state.env_steps < session.total_steps:
            session.end_round(None)
            return
        self.metric_sums = {}
        state.metric_updates = 0
        state.logged_at = state.env_steps
        columns, shown = hooks.round_row(self, means)
        elapsed, steps = session.round_rate()
        recent = list(self.runner.recent_returns)[-10:]
        row = {
            "env_steps": state.env_steps, "updates": state.updates, "rounds": state.rounds, **columns,
            "batch_size": state.batch_size, "iterations": state.iterations,
            "train_episode_return": float(np.mean(recent)) if recent else None,
            "steps_per_s": steps / elapsed, "updates_per_s": count / elapsed,
        }
        session.end_round(row, **shown)

    # -- persistence ---------------------------------------------------------------------------------
    def state_dict(self, include_buffer: bool) -> dict[str, Any]:
        state = {
            "loop": asdict(self.state),
            "learner": self.learner.state_dict(),
            "hooks": self.hooks.state_dict(),
            "runner": self.runner.state_dict(),
            "metric_sums": dict(self.metric_sums),
            "rng": {"act": self.act_generator.get_state(), "update": self.update_generator.get_state(),
                    "warmup": encode_numpy_rng_state(self.warmup_rng.bit_generator.state)},
        }
        if include_buffer:
            state["buffer"] = self.buffer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any], buffer: bool = True) -> None:
        self.learner.load_state_dict(state["learner"])
        self.hooks.load_state_dict(state["hooks"])
        self.state = LoopState(**state["loop"])
        self.runner.load_state_dict(state["runner"])
        self.act_generator.set_state(state["rng"]["act"])
        self.update_generator.set_state(state["rng"]["update"])
        self.warmup_rng.bit_generator.state = decode_numpy_rng_state(state["rng"]["warmup"])
        if buffer and "buffer" in state:
            self.buffer.load_state_dict(state["buffer"])
        if "metric_sums" in state:  # with the count of updates in them, restored with the loop's state
            self.metric_sums = dict(state["metric_sums"])
        else:  # a checkpoint saved without them: the metrics restart; the counters and schedule carry on
            self.metric_sums = {}
            self.state.metric_updates = 0


# -- one seed or several -------------------------------------------------------------------------------
def train_runs(runs: Sequence[OffPolicyRun], total_steps: int,
               open_session: Callable[[int], Any]) -> None:
    """Train every run to ``total_steps`` samplings. ``open_session(i)`` gives run i's session, a context
    manager (its run directory, schedule, progress output and Ctrl-C); several runs train side by side."""
    actor = runs[0].learner.group_actor() if len(runs) > 1 else None
    with ExitStack() as stack:
        for i, run in enumerate(runs):
            run.session = stack.enter_context(open_session(i))
        realign(runs)
        while True:
            running = [r for r in runs if r.running(total_steps)]
            if not running:
                break
            for run in running:
                if run.state.phase == "warmup":
                    run.warmup(total_steps)
            explore_together([r for r in running if r.state.phase == "explore" and r.state.env_steps < total_steps],
                              total_steps, actor)
            update_together([r for r in running if r.state.phase == "update"])


_PHASES = ("warmup", "explore", "update")


def round_position(state: LoopState) -> tuple[int, int, int, int]:
    """Where a seed stands in its rounds: the seeds of a group at one position explore and update in lockstep."""
    return state.rounds, _PHASES.index(state.phase), state.round_step, state.round_update


def realign(runs: Sequence[OffPolicyRun]) -> None:
    """Seeds of a group that resumed at different positions (a kill came between two seeds' checkpoints of one
    round) go back to the position of the one furthest behind, where each of them kept a checkpoint there. In
    lockstep again, they train as they would have without the kill; a round apart, they would act and update
    apart, which matches the grouped computation only to floating-point tolerance."""
    behind = min(round_position(r.state) for r in runs)
    ahead = [r for r in runs if round_position(r.state) != behind]
    kept = [r.session.kept_checkpoint(lambda state: round_position(LoopState(**state["loop"])) == behind)
            for r in ahead]
    if ahead and all(k is not None for k in kept):
        for run, checkpoint in zip(ahead, kept, strict=True):
            run.session.go_back_to(checkpoint, "the seeds trained together resumed at different points of their "
                                               "rounds")


def explore_together(runs: list[OffPolicyRun], total_steps: int, actor: GroupActor | None) -> None:
    """Part I for every exploring seed at once: rounds run step by step side by side, each seed's action
    drawn exactly as :meth:`OffPolicyRun.act` draws it (its round ends when its own T steps are done)."""
    if len(runs) <= 1 or actor is None:
        for run in runs:
            run.explore(total_steps)
        return
    for run in runs:
        run.begin_round(total_steps)
    # The policies do not change during Part I, so their parameters are stacked once per round.
    actor.stack([r.learner for r in runs])
    first = runs[0]
    idle = torch.zeros((1, first.act_dim), device=first.device)
    while True:
        active = [i for i, r in enumerate(runs) if r.state.round_step < r.state.round_length]
        if not active:
            break
        # A seed whose round is over keeps zeros: reading its observation could start its next episode.
        obs = np.zeros((len(runs), *first.buffer.obs_shape), dtype=first.buffer.obs_dtype)
        noise = [idle] * len(runs)
        for i in active:
            obs[i] = runs[i].runner.current_obs()
            noise[i] = runs[i].exploration_noise()
        actions = actor.explore(obs, torch.cat(noise))
        for i in active:
            runs[i].explore_step(actions[i], total_steps)
    for run in runs:
        run.end_exploration()


def update_together(runs: list[OffPolicyRun]) -> None:
    """Part II: the seeds whose update phases have the same shape are updated together."""
    groups: dict[tuple[int, int, Any], list[OffPolicyRun]] = {}
    for run in runs:
        key = (run.state.iterations - run.state.round_update, run.state.batch_size, run.learner.group_key())
        groups.setdefault(key, []).append(run)
    for (remaining, _, _), members in groups.items():
        group = members[0].learner.group([r.learner for r in members]) if len(members) > 1 else None
        if group is None:
            for run in members:
                run.update_phase()
            continue
        try:
            for _ in range(remaining):
                inputs = [r.update_inputs() for r in members]
                batch = Batch(*(torch.stack([x[0][f] for x in inputs]) for f in range(len(Batch._fields))))
                noise = torch.stack([x[1] for x in inputs])
                for run, terms in zip(members, group.update(batch, noise), strict=True):
                    run.record_update(terms)
                for run in members:
                    run.session.check_interrupt()
        finally:
            # Also on Ctrl-C: each seed's checkpoint must hold the parameters its counters describe.
            group.close()
        for run in members:
            run.end_round()
