import numpy as np
import pytest
import torch

from siac.algos.siac.losses import soft_td_target
from siac.core.buffer import ReplayBuffer


def _fill(buffer: ReplayBuffer, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        buffer.add(np.full(2, i), np.full(1, i / 100), float(i), np.full(2, i + 1), terminated=(i % 5 == 4))


def test_wrap_around_overwrites_oldest_and_caps_size():
    buffer = ReplayBuffer(4, 2, act_dim=1)
    _fill(buffer, 6)
    assert len(buffer) == 4 and buffer.position == 2 and buffer.total_added == 6
    # slots 0, 1 hold transitions 4, 5; slots 2, 3 still hold 2, 3
    assert buffer.reward.tolist() == [4.0, 5.0, 2.0, 3.0]
    assert buffer.terminated.tolist() == [1.0, 0.0, 0.0, 0.0]
    torch.testing.assert_close(buffer.next_obs[0], torch.tensor([5.0, 5.0]))


def test_sample_shapes_and_only_stored_rows():
    buffer = ReplayBuffer(100, 2, act_dim=1)
    _fill(buffer, 10)
    batch = buffer.sample(64, torch.Generator().manual_seed(0))
    assert batch.obs.shape == (64, 2) and batch.action.shape == (64, 1)
    assert batch.reward.shape == (64,) and batch.terminated.shape == (64,)
    assert batch.reward.max() <= 9 and batch.reward.min() >= 0
    # rows stay consistent: next_obs = obs + 1 for every sampled transition
    torch.testing.assert_close(batch.next_obs, batch.obs + 1)


def test_sample_is_deterministic_under_a_generator():
    buffer = ReplayBuffer(100, 2, act_dim=1)
    _fill(buffer, 50)
    a = buffer.sample(8, torch.Generator().manual_seed(3)).reward
    b = buffer.sample(8, torch.Generator().manual_seed(3)).reward
    assert torch.equal(a, b)


def test_empty_buffer_refuses_to_sample():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, 2, 1).sample(1, torch.Generator())


def test_truncated_transition_bootstraps_and_terminated_does_not():
    buffer = ReplayBuffer(4, 1, act_dim=1)
    # a time-limit cut is stored as not terminated; a true end as terminated
    buffer.add(np.zeros(1), np.zeros(1), 1.0, np.ones(1), terminated=False)  # truncated
    buffer.add(np.zeros(1), np.zeros(1), 1.0, np.ones(1), terminated=True)
    terminated = buffer.terminated[:2]
    y = soft_td_target(buffer.reward[:2], terminated, torch.tensor([10.0, 10.0]), torch.tensor([10.0, 10.0]),
                       torch.zeros(2), torch.tensor(0.0), gamma=0.5)
    torch.testing.assert_close(y, torch.tensor([6.0, 1.0]))


def test_state_dict_round_trip_keeps_ring_position():
    buffer = ReplayBuffer(8, 2, act_dim=1)
    _fill(buffer, 11)
    restored = ReplayBuffer(8, 2, act_dim=1)
    restored.load_state_dict(buffer.state_dict())
    assert (restored.size, restored.position, restored.total_added) == (8, 3, 11)
    for key in ("obs", "action", "reward", "next_obs", "terminated"):
        assert torch.equal(getattr(restored, key)[:8], getattr(buffer, key)[:8])
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(16, 2, act_dim=1).load_state_dict(buffer.state_dict())


def test_sampling_work_does_not_grow_with_the_buffer_fill():
    """Structural: every tensor that sampling creates has O(batch) elements, whatever the fill."""
    from torch.utils._python_dispatch import TorchDispatchMode

    class Sizes(TorchDispatchMode):
        def __init__(self):
            super().__init__()
            self.largest = 0

        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            for t in out if isinstance(out, (tuple, list)) else (out,):
                if isinstance(t, torch.Tensor):
                    self.largest = max(self.largest, t.numel())
            return out

    largest = []
    for fill in (100, 50_000):
        buffer = ReplayBuffer(50_000, 4, act_dim=2)
        buffer.obs[:fill] = 0.0
        buffer.size = fill
        with Sizes() as sizes:
            buffer.sample(32, torch.Generator().manual_seed(0))
        largest.append(sizes.largest)
    assert largest[0] == largest[1] == 32 * 4
