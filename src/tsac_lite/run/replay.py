"""Replay buffer with one preallocated ring per task.

Every step of the benchmark adds one transition per task, so the buffer is laid out as (task, slot): the task id of a
transition is its row, and an equal share per task is one draw of slots per row. Each transition holds the
observation, the action, the dense reward R_i, the sparse reward R_i^s, the next observation (the true last one when
an episode ended) and a terminal flag (False on a time-limit truncation, which must be bootstrapped).
"""

from __future__ import annotations

import numpy as np
import torch

from tsac_lite.algos.contract import Batch

SAMPLING_MODES = ("equal", "uniform")
"""How :meth:`ReplayBuffer.sample` draws a mini-batch (``TrainConfig.sampling``)."""
TIME_LIMIT_NEXT_OBS = ("final", "reset")
"""What a run stores as the next observation of a transition that the time limit ended
(``TrainConfig.time_limit_next_obs``): the episode's true last observation, or the one the reset after it gave."""
_FIELDS = ("obs", "action", "reward", "sparse_reward", "next_obs", "terminal")


class ReplayBuffer:
    """``capacity`` transitions in all, ``capacity // num_tasks`` per task, oldest overwritten first."""

    def __init__(self, num_tasks: int, obs_dim: int, act_dim: int, capacity: int):
        if capacity < num_tasks:
            raise ValueError(f"capacity={capacity} is below one transition per task ({num_tasks} tasks)")
        self.num_tasks, self.obs_dim, self.act_dim = num_tasks, obs_dim, act_dim
        self.capacity_per_task = capacity // num_tasks
        shape = (num_tasks, self.capacity_per_task)
        # np.full writes every page now: np.zeros would defer that to page faults inside the env loop.
        self.obs = np.full(shape + (obs_dim,), 0.0, np.float32)
        self.action = np.full(shape + (act_dim,), 0.0, np.float32)
        self.reward = np.full(shape, 0.0, np.float32)
        self.sparse_reward = np.full(shape, 0.0, np.float32)
        self.next_obs = np.full(shape + (obs_dim,), 0.0, np.float32)
        self.terminal = np.full(shape, 0.0, np.float32)
        self.pos = 0
        """Next slot to write, shared by all tasks."""
        self.size = 0
        """Transitions stored per task."""

    def __len__(self) -> int:
        return self.size * self.num_tasks

    def add(self, obs, action, reward, sparse_reward, next_obs, terminal) -> None:
        """Store one transition per task; each argument has one row per task, in task order."""
        p = self.pos
        self.obs[:, p] = obs
        self.action[:, p] = action
        self.reward[:, p] = reward
        self.sparse_reward[:, p] = sparse_reward
        self.next_obs[:, p] = next_obs
        self.terminal[:, p] = terminal
        self.pos = (p + 1) % self.capacity_per_task
        self.size = min(self.size + 1, self.capacity_per_task)

    def sample(self, batch_size_per_task: int, rng: np.random.Generator, mode: str = "equal") -> Batch:
        """Draw ``batch_size_per_task * num_tasks`` transitions with replacement.

        ``mode='equal'`` takes exactly ``batch_size_per_task`` from every task (rows ordered task by task);
        ``mode='uniform'`` draws from all stored transitions alike, so a task's share varies from batch to batch.
        """
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        n = batch_size_per_task
        if mode == "equal":
            task = np.repeat(np.arange(self.num_tasks), n)
            slot = rng.integers(0, self.size, size=self.num_tasks * n)
        elif mode == "uniform":
            flat = rng.integers(0, self.num_tasks * self.size, size=self.num_tasks * n)
            task, slot = np.divmod(flat, self.size)
        else:
            raise ValueError(f"mode={mode!r} is not one of {list(SAMPLING_MODES)}")
        arrays = {name: torch.from_numpy(getattr(self, name)[task, slot]) for name in _FIELDS}
        return Batch(**arrays, task=torch.from_numpy(task.astype(np.int64)))

    def state_dict(self) -> dict:
        """The stored transitions (only the filled slots) and the write position."""
        state = {name: getattr(self, name)[:, : self.size].copy() for name in _FIELDS}
        state.update(pos=self.pos, size=self.size, capacity_per_task=self.capacity_per_task)
        return state

    def load_state_dict(self, state: dict) -> None:
        if state["capacity_per_task"] != self.capacity_per_task:
            raise ValueError(f"checkpoint buffer holds {state['capacity_per_task']} slots per task, "
                             f"this buffer {self.capacity_per_task}")
        for name in _FIELDS:
            getattr(self, name)[:, : state["size"]] = state[name]
        self.pos, self.size = int(state["pos"]), int(state["size"])


def newest(state: dict, name: str, n: int) -> np.ndarray:
    """The newest ``n`` (at most all stored) entries of field ``name`` of each task, oldest first, from a buffer's
    :meth:`ReplayBuffer.state_dict`: its slots in write order, which once the ring is full start at ``pos``."""
    size, pos = int(state["size"]), int(state["pos"])
    order = np.arange(size) if size < int(state["capacity_per_task"]) else (np.arange(size) + pos) % size
    return np.asarray(state[name])[:, order[max(0, size - n):]]
