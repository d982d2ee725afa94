"""Per-task replay buffers (PEARL's RL and context buffers; any meta-RL method that samples meta-batches of
tasks): one ring buffer per task in a single growing TensorDict storage, sampled ``[tasks, batch]`` at once."""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase

__all__ = ["MultiTaskReplayBuffer"]


class MultiTaskReplayBuffer:
    """``num_tasks`` replay buffers of up to ``capacity`` transitions each (a ring: the oldest are
    overwritten), in one ``[num_tasks, allocated]`` TensorDict that grows by doubling up to ``capacity``.

    :meth:`extend` appends rows of transitions to their tasks' buffers, :meth:`sample` draws ``B``
    transitions uniformly from each of ``T`` given tasks' own buffers (``[T, B]``), :meth:`clear` empties
    tasks (PEARL refreshes a task's context buffer at each of its collections).

    Args:
        num_tasks: the number of task buffers.
        capacity: transitions per task.
        generator: the sampling generator (default: torch's global one).

    Examples:
        >>> from tensordict import TensorDict
        >>> buf = MultiTaskReplayBuffer(num_tasks=3, capacity=100)
        >>> buf.extend(torch.tensor([0, 2]), TensorDict({"x": torch.tensor([[1.0] * 5, [2.0] * 5])}, [2, 5]))
        >>> buf.sizes().tolist()
        [5, 0, 5]
        >>> buf.sample(torch.tensor([2, 0]), 4)["x"]
        tensor([[2., 2., 2., 2.],
                [1., 1., 1., 1.]])
    """

    def __init__(self, num_tasks: int, capacity: int, *, generator: torch.Generator | None = None):
        for name, value in (("num_tasks", num_tasks), ("capacity", capacity)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"MultiTaskReplayBuffer: {name} must be an integer >= 1, got {value!r}")
        self.num_tasks, self.capacity, self.generator = num_tasks, capacity, generator
        self.data: TensorDictBase | None = None
        self._size = torch.zeros(num_tasks, dtype=torch.long)
        self._next = torch.zeros(num_tasks, dtype=torch.long)

    def sizes(self) -> torch.Tensor:
        """Transitions held per task, ``[num_tasks]``."""
        return self._size.clone()

    def __len__(self) -> int:
        return int(self._size.sum())

    def _task_ids(self, task_ids, what: str) -> torch.Tensor:
        ids = torch.as_tensor(task_ids)
        if ids.is_floating_point() or ids.dtype == torch.bool:
            raise ValueError(f"MultiTaskReplayBuffer.{what}: task ids must be integers, got dtype {ids.dtype} "
                             f"(a fractional id would be truncated to another task)")
        ids = ids.long().reshape(-1).cpu()
        if ids.numel() and (int(ids.min()) < 0 or int(ids.max()) >= self.num_tasks):
            raise ValueError(f"MultiTaskReplayBuffer.{what}: task ids must lie in [0, {self.num_tasks}), got "
                             f"{ids.tolist()[:8]}")
        return ids

    def _grow(self, needed: int, like: TensorDictBase) -> None:
        allocated = 0 if self.data is None else self.data.batch_size[1]
        if needed <= allocated:
            return
        new = max(needed, min(self.capacity, max(2 * allocated, 1024)))
        template = like[:1, :1].expand(self.num_tasks, new).clone().zero_()
        if self.data is not None:
            template[:, :allocated] = self.data
        self.data = template

    def extend(self, task_ids, transitions: TensorDictBase) -> None:
        """Append ``transitions`` ``[n, L]`` (row ``i``: ``L`` transitions of task ``task_ids[i]``)."""
        ids = self._task_ids(task_ids, "extend")
        if transitions.batch_dims != 2 or transitions.batch_size[0] != ids.numel():
            raise ValueError(f"MultiTaskReplayBuffer.extend: transitions must be [{ids.numel()} tasks, L], got "
                             f"{tuple(transitions.batch_size)}")
        if self.data is not None and set(transitions.keys(True, True)) != set(self.data.keys(True, True)):
            raise ValueError(f"MultiTaskReplayBuffer.extend: the transitions' keys "
                             f"{sorted(map(str, transitions.keys(True, True)))} differ from the stored "
                             f"{sorted(map(str, self.data.keys(True, True)))}")
        L = transitions.batch_size[1]
        if L > self.capacity:
            transitions, L = transitions[:, -self.capacity:], self.capacity
        transitions = transitions.detach()
        for row, k in enumerate(ids.tolist()):
            start = int(self._next[k])
            self._grow(min(self.capacity, start + L), transitions)
            pos = (start + torch.arange(L)) % self.capacity
            self.data[k, pos.to(self.data.device)] = transitions[row].to(self.data.device)
            self._next[k] = (start + L) % self.capacity
            self._size[k] = min(self.capacity, int(self._size[k]) + L)

    def clear(self, task_ids) -> None:
        """Empty the buffers of ``task_ids`` (their storage stays allocated)."""
        ids = self._task_ids(task_ids, "clear")
        self._size[ids] = 0
        self._next[ids] = 0

    def sample(self, task_ids, batch_size: int) -> TensorDict:
        """``batch_size`` transitions drawn uniformly (with replacement) from each task's buffer: ``[T, B]``."""
        ids = self._task_ids(task_ids, "sample")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"MultiTaskReplayBuffer.sample: batch_size must be an integer >= 1, got "
                             f"{batch_size!r}")
        sizes = self._size[ids]
        if self.data is None or bool((sizes == 0).any()):
            empty = ids[sizes == 0].tolist() if self.data is not None else ids.tolist()
            raise ValueError(f"MultiTaskReplayBuffer.sample: task(s) {empty[:8]} have no transitions yet")
        u = torch.rand(ids.numel(), batch_size, generator=self.generator)
        idx = (u * sizes.unsqueeze(-1)).long().clamp_max(sizes.unsqueeze(-1) - 1)
        dev = self.data.device
        return self.data[ids.to(dev).unsqueeze(-1), idx.to(dev)]
