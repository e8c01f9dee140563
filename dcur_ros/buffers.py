"""Replay storage: the teacher data, the student's own buffer, and the mixed sampler.

Storage is numpy float32 as in SpinningUp; a minibatch is gathered with index arrays
and handed to torch with `torch.from_numpy` (no copy). `done` is `terminated` only:
a transition cut by the time limit (truncated) still bootstraps from its next state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from dcur_ros.errors import ContinuityError, DcurError
from dcur_ros.transitions import TransitionArrays


@dataclass
class Batch:
    """A minibatch of float32 tensors; `done` is 1.0 where the episode terminated."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    obs2: torch.Tensor
    done: torch.Tensor

    def __len__(self) -> int:
        return int(self.rew.shape[0])


def _batch(obs: np.ndarray, act: np.ndarray, rew: np.ndarray, obs2: np.ndarray, done: np.ndarray) -> Batch:
    return Batch(
        obs=torch.from_numpy(obs),
        act=torch.from_numpy(act),
        rew=torch.from_numpy(rew),
        obs2=torch.from_numpy(obs2),
        done=torch.from_numpy(done),
    )


class _Storage:
    """Preallocated float32 columns shared by both buffer types."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int) -> None:
        if obs_dim < 1 or act_dim < 1:
            raise ValueError(f"obs_dim and act_dim must be >= 1, got {obs_dim}, {act_dim}")
        if capacity < 0:
            raise ValueError(f"capacity must be >= 0, got {capacity}")
        self.obs_dim = int(obs_dim)
        self.act_dim = int(act_dim)
        self.capacity = int(capacity)
        self.obs_buf = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.obs2_buf = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.act_buf = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rew_buf = np.zeros(capacity, dtype=np.float32)
        self.done_buf = np.zeros(capacity, dtype=np.float32)
        self.size = 0

    def rows(self, idx: np.ndarray) -> Batch:
        """The rows at `idx` (fancy indexing copies, so the batch owns its memory)."""
        return _batch(
            self.obs_buf[idx], self.act_buf[idx], self.rew_buf[idx], self.obs2_buf[idx], self.done_buf[idx]
        )


class ReplayBuffer(_Storage):
    """The student's own online data: a FIFO ring buffer like SpinningUp's ReplayBuffer."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int) -> None:
        super().__init__(obs_dim, act_dim, capacity)
        if capacity < 1:
            raise ValueError(f"ReplayBuffer capacity must be >= 1, got {capacity}")
        self.ptr = 0

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, obs2: np.ndarray, done: bool) -> None:
        """Store one transition; `done` must be `terminated` (not truncated)."""
        self.obs_buf[self.ptr] = obs
        self.obs2_buf[self.ptr] = obs2
        self.act_buf[self.ptr] = act
        self.rew_buf[self.ptr] = rew
        self.done_buf[self.ptr] = float(done)
        self.ptr = (self.ptr + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """`batch_size` rows drawn uniformly with replacement from [0, size)."""
        if self.size == 0:
            raise DcurError("cannot sample from an empty replay buffer")
        return self.rows(rng.integers(0, self.size, size=batch_size))


class TeacherData(_Storage):
    """The teacher's N transitions in index order, possibly arriving in chunks.

    Row i is teacher index i. `append` accepts only the next contiguous run of
    indices, so a dropped or repeated chunk (e.g. over ROS) is an error, not a
    silently shifted curriculum.
    """

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        super().__init__(obs_dim, act_dim, capacity)

    @property
    def n(self) -> int:
        """N, the full size of the teacher data once it has all arrived."""
        return self.capacity

    @property
    def full(self) -> bool:
        return self.size == self.capacity

    @property
    def observations(self) -> np.ndarray:
        """The states received so far (a view, rows [0, size))."""
        return self.obs_buf[: self.size]

    def append(self, arrays: TransitionArrays) -> None:
        """Add the transitions [arrays.first_index, first_index + len) after the ones held."""
        count = len(arrays)
        if arrays.observation_dim != self.obs_dim or arrays.action_dim != self.act_dim:
            raise ContinuityError(
                f"teacher data dims mismatch: expected obs_dim={self.obs_dim}, act_dim={self.act_dim}, "
                f"got obs_dim={arrays.observation_dim}, act_dim={arrays.action_dim}"
            )
        if arrays.next_observations.shape != (count, self.obs_dim) or arrays.actions.shape[0] != count:
            raise ContinuityError(
                f"teacher data chunk at index {arrays.first_index} has inconsistent array lengths"
            )
        if arrays.first_index != self.size:
            what = "gap" if arrays.first_index > self.size else "duplicate"
            raise ContinuityError(
                f"teacher data {what}: expected index {self.size}, got {arrays.first_index}"
            )
        end = self.size + count
        if end > self.capacity:
            raise ContinuityError(f"teacher data overflow: N={self.capacity}, got indices up to {end - 1}")
        rows = slice(self.size, end)
        # Slice assignment converts float64 -> float32 in one vectorised pass.
        self.obs_buf[rows] = arrays.observations
        self.act_buf[rows] = arrays.actions
        self.rew_buf[rows] = arrays.rewards
        self.obs2_buf[rows] = arrays.next_observations
        self.done_buf[rows] = arrays.terminated
        self.size = end

    @classmethod
    def from_arrays(cls, arrays: TransitionArrays) -> TeacherData:
        """The whole teacher data from one run of transitions that starts at index 0."""
        arrays.check_from_zero("teacher data")
        data = cls(len(arrays), arrays.observation_dim, arrays.action_dim)
        data.append(arrays)
        return data


class MixedSampler:
    """Uniform minibatches over teacher indices [low, high) together with all student rows.

    This is the paper's apprenticeship sampling: apply the curriculum to the teacher
    data, join the eligible tuples with the whole student buffer, and sample
    uniformly from the union. Either source may be None (pure offline, or no teacher).
    """

    def __init__(
        self, teacher: TeacherData | None, student: ReplayBuffer | None, rng: np.random.Generator
    ) -> None:
        if (
            teacher is not None
            and student is not None
            and (teacher.obs_dim != student.obs_dim or teacher.act_dim != student.act_dim)
        ):
            raise ContinuityError(
                f"teacher dims (obs {teacher.obs_dim}, act {teacher.act_dim}) differ from student "
                f"buffer dims (obs {student.obs_dim}, act {student.act_dim})"
            )
        if teacher is None and student is None:
            raise ValueError("MixedSampler needs a teacher data store, a student buffer, or both")
        self.teacher = teacher
        self.student = student
        self.rng = rng

    def sample(self, batch_size: int, low: int, high: int) -> tuple[Batch, np.ndarray]:
        """A batch and the teacher index of each row (-1 where the row is student data)."""
        low, high = int(low), int(high)
        if low < 0 or high < low:
            raise ContinuityError(f"invalid curriculum window [{low}, {high})")
        received = 0 if self.teacher is None else self.teacher.size
        if high > received:
            raise ContinuityError(
                f"curriculum window [{low}, {high}) needs teacher indices up to {high - 1}, "
                f"but only {received} have arrived"
            )
        n_teacher = high - low
        n_student = 0 if self.student is None else self.student.size
        total = n_teacher + n_student
        if total == 0:
            raise DcurError(
                f"nothing to sample: curriculum window [{low}, {high}) is empty and there is no student data"
            )
        j = self.rng.integers(0, total, size=batch_size)
        if n_student == 0:
            idx = j + low
            return self.teacher.rows(idx), idx
        if n_teacher == 0:
            return self.student.rows(j - n_teacher), np.full(batch_size, -1, dtype=np.int64)

        from_teacher = j < n_teacher
        teacher_pos = np.flatnonzero(from_teacher)
        student_pos = np.flatnonzero(~from_teacher)
        t_idx = j[teacher_pos] + low
        s_idx = j[student_pos] - n_teacher
        teacher, student = self.teacher, self.student
        columns = []
        for t_col, s_col in (
            (teacher.obs_buf, student.obs_buf),
            (teacher.act_buf, student.act_buf),
            (teacher.rew_buf, student.rew_buf),
            (teacher.obs2_buf, student.obs2_buf),
            (teacher.done_buf, student.done_buf),
        ):
            out = np.empty((batch_size, *t_col.shape[1:]), dtype=np.float32)
            out[teacher_pos] = t_col[t_idx]
            out[student_pos] = s_col[s_idx]
            columns.append(out)
        indices = np.full(batch_size, -1, dtype=np.int64)
        indices[teacher_pos] = t_idx
        return _batch(*columns), indices
