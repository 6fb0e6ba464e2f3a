"""Tests for siac.core.evaluation: the vectorised evaluation protocol and video recording."""

from __future__ import annotations

import numpy as np
import pytest

from siac.core.envs import resolve_task
from siac.core.evaluation import EvalResult, Evaluator, record_video

PENDULUM_STEPS = 200


class CountingPolicy:
    """Zero actions; remembers the shape of every batch it was called with."""

    def __init__(self, act_dim: int = 1) -> None:
        self.act_dim = act_dim
        self.batch_shapes: list[tuple[int, ...]] = []
        self.dtypes: list[np.dtype] = []

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.batch_shapes.append(obs.shape)
        self.dtypes.append(obs.dtype)
        return np.zeros((obs.shape[0], self.act_dim), dtype=np.float32)


@pytest.fixture(scope="module")
def pendulum():
    return resolve_task("Pendulum-v1")


def test_shapes_and_batched_calls(pendulum):
    policy = CountingPolicy()
    with Evaluator(pendulum, n_episodes=5, seed=3) as evaluator:
        result = evaluator.evaluate(policy)
    assert isinstance(result, EvalResult)
    assert result.n_episodes == 5
    assert result.returns.shape == (5,) and result.lengths.shape == (5,)
    assert np.all(result.lengths == PENDULUM_STEPS)
    assert result.mean_return == pytest.approx(result.returns.mean())
    assert result.std_return == pytest.approx(result.returns.std())
    assert result.std_return > 0  # different seeds, different initial states
    assert result.wall_time_s > 0
    # one policy call per time step, on the stacked observations of all 5 envs
    assert len(policy.batch_shapes) == PENDULUM_STEPS
    assert set(policy.batch_shapes) == {(5, 3)}
    assert set(policy.dtypes) == {np.dtype(np.float32)}


def test_determinism_and_waves(pendulum):
    policy = CountingPolicy()
    evaluator = Evaluator(pendulum, n_episodes=5, seed=11, max_parallel=2)
    try:
        first = evaluator.evaluate(policy)
        envs = list(evaluator._envs)
        second = evaluator.evaluate(policy)
        assert evaluator._envs == envs  # created once, reused
        assert len(envs) == 2
    finally:
        evaluator.close()
    np.testing.assert_array_equal(first.returns, second.returns)
    # waves of 2, 2 and 1 envs, 200 steps each, for each of the two evaluations
    assert len(policy.batch_shapes) == 2 * 3 * PENDULUM_STEPS
    assert policy.batch_shapes[:PENDULUM_STEPS] == [(2, 3)] * PENDULUM_STEPS
    assert policy.batch_shapes[2 * PENDULUM_STEPS : 3 * PENDULUM_STEPS] == [(1, 3)] * PENDULUM_STEPS

    with Evaluator(pendulum, n_episodes=5, seed=11, max_parallel=5) as all_at_once:
        parallel = all_at_once.evaluate(CountingPolicy())
    np.testing.assert_array_equal(first.returns, parallel.returns)


def test_running_batch_shrinks_as_episodes_end():
    spec = resolve_task("tests.core._custom_env:CustomEnv-v0")
    shapes: list[int] = []

    def toward_origin(obs: np.ndarray) -> np.ndarray:
        shapes.append(obs.shape[0])
        return -np.sign(obs).astype(np.float32)

    with Evaluator(spec, n_episodes=6, seed=0) as evaluator:
        result = evaluator.evaluate(toward_origin)
    assert len(set(result.lengths.tolist())) > 1  # episodes of different lengths
    assert shapes == sorted(shapes, reverse=True)
    assert shapes[0] == 6
    assert sum(shapes) == int(result.lengths.sum())
    assert len(shapes) == int(result.lengths.max())


def test_wrong_action_shape_is_an_error(pendulum):
    with Evaluator(pendulum, n_episodes=2, seed=0) as evaluator:
        with pytest.raises(ValueError, match="expected \\(2, 1\\)"):
            evaluator.evaluate(lambda obs: np.zeros((obs.shape[0], 3)))


def test_record_video_writes_a_file(tmp_path, pendulum):
    shapes: list[tuple[int, ...]] = []

    def policy(obs: np.ndarray) -> np.ndarray:
        shapes.append(obs.shape)
        return np.ones((1, 1), dtype=np.float32)

    target = tmp_path / "videos" / "ep.mp4"
    path, episode_return = record_video(pendulum, policy, target, seed=0, max_steps=20)
    assert path.exists() and path.stat().st_size > 1000
    assert path.suffix in (".mp4", ".gif")
    assert shapes == [(1, 3)] * 20
    assert np.isfinite(episode_return) and episode_return < 0


def test_record_video_gif(tmp_path):
    spec = resolve_task("tests.core._custom_env:CustomEnv-v0")
    path, _ = record_video(spec, lambda obs: np.zeros((1, 1)), tmp_path / "ep.gif", seed=0, fps=10)
    assert path == tmp_path / "ep.gif"
    assert path.read_bytes()[:6] in (b"GIF87a", b"GIF89a")
