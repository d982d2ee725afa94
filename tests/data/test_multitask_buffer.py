"""MultiTaskReplayBuffer: each task samples its own transitions, rings overwrite the oldest, clear, errors."""
import pytest
import torch
from tensordict import TensorDict

from brl_torchrl.data import MultiTaskReplayBuffer


def _rows(values):
    v = torch.as_tensor(values, dtype=torch.float32)
    return TensorDict({"x": v, "next": {"y": -v}}, list(v.shape))


def test_each_task_samples_its_own_transitions():
    buf = MultiTaskReplayBuffer(4, 50, generator=torch.Generator().manual_seed(0))
    buf.extend(torch.tensor([0, 1, 3]), _rows([[0.0] * 7, [1.0] * 7, [3.0] * 7]))
    buf.extend(torch.tensor([1]), _rows([[11.0] * 3]))
    assert buf.sizes().tolist() == [7, 10, 0, 7] and len(buf) == 24
    out = buf.sample(torch.tensor([3, 1, 0]), 200)
    assert out.batch_size == (3, 200)
    assert set(out["x"][0].tolist()) == {3.0} and set(out["x"][1].tolist()) == {1.0, 11.0}
    assert bool((out["next", "y"] == -out["x"]).all())


def test_ring_keeps_the_newest_and_grows():
    buf = MultiTaskReplayBuffer(2, 5)
    buf.extend([0], _rows([[1.0, 2.0, 3.0, 4.0]]))
    buf.extend([0], _rows([[5.0, 6.0, 7.0]]))
    assert buf.sizes().tolist() == [5, 0]
    assert sorted(buf.sample([0], 500)["x"][0].unique().tolist()) == [3.0, 4.0, 5.0, 6.0, 7.0]
    buf.extend([1], _rows([list(range(12))]))  # longer than the capacity: its last 5
    assert sorted(buf.sample([1], 500)["x"][0].unique().tolist()) == [7.0, 8.0, 9.0, 10.0, 11.0]


def test_clear_and_errors():
    buf = MultiTaskReplayBuffer(2, 8)
    buf.extend([0, 1], _rows([[1.0] * 3, [2.0] * 3]))
    buf.clear([0])
    assert buf.sizes().tolist() == [0, 3]
    with pytest.raises(ValueError, match=r"task\(s\) \[0\] have no transitions"):
        buf.sample([0, 1], 4)
    buf.extend([0], _rows([[9.0] * 2]))
    assert set(buf.sample([0], 50)["x"][0].tolist()) == {9.0}
    with pytest.raises(ValueError, match=r"\[0, 2\)"):
        buf.extend([2], _rows([[1.0]]))
    with pytest.raises(ValueError, match="keys"):
        buf.extend([0], TensorDict({"z": torch.zeros(1, 2)}, [1, 2]))
    with pytest.raises(ValueError, match="capacity"):
        MultiTaskReplayBuffer(2, 0)
    with pytest.raises(ValueError, match="batch_size"):
        buf.sample([1], 0)
