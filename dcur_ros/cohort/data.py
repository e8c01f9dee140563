"""The teacher data of a cohort: held once, sampled by every member in its own window.

`CohortData` is what the cohort loop reads: the one `TeacherData` and, at step t, each
member's window. `InProcessCohortData` computes them from the members' schedules;
`GatedCohortData` wraps a single-student `StudentData` whose `window(t)` is the union
of the members' windows (the ROS player's feed, which blocks until the teacher indices
below the largest high have arrived) and then hands each member its own window.

`CohortSampler` draws each member's minibatch exactly as `buffers.MixedSampler` does
for a single run (same draws from the member's own numpy Generator, same rows), into
preallocated (M, B, ...) arrays, and hands them to the device: on CPU as tensors over
the same memory, on a GPU through a small ring of pinned buffers copied asynchronously.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np
import torch

from dcur_ros.buffers import Batch, ReplayBuffer, TeacherData
from dcur_ros.cohort.schedule import UnionSchedule
from dcur_ros.curriculum import CurriculumSchedule
from dcur_ros.errors import ContinuityError, DcurError


class CohortData(Protocol):
    """The cohort's teacher data and, at student step t, every member's window [low, high)."""

    teacher: TeacherData

    def windows(self, t: int) -> list[tuple[int, int]]: ...


class InProcessCohortData:
    """All teacher data up front; each member's window from its own schedule."""

    def __init__(self, teacher: TeacherData, schedules: Sequence[CurriculumSchedule]) -> None:
        self.teacher = teacher
        self.schedules = list(schedules)
        self._step: int | None = None
        self._windows: list[tuple[int, int]] = []

    def windows(self, t: int) -> list[tuple[int, int]]:
        step = self.schedules[0].refresh_step(t)
        if step != self._step:
            self._step, self._windows = step, [s.window_at(t) for s in self.schedules]
        return self._windows


class GatedCohortData:
    """Per-member windows over a `StudentData` that gates by the union of the members' windows.

    `source.window(t)` must return (and, over ROS, wait for) the union window, and
    `source.teacher` must exist once it has; the members' schedules are built when
    `source.teacher.n` (N) is known, i.e. here.
    """

    def __init__(self, source, curricula: Sequence, start_step: int, refresh_every: int) -> None:
        self.source = source
        self.teacher: TeacherData = source.teacher
        self.schedules = [CurriculumSchedule(c, self.teacher.n, start_step, refresh_every) for c in curricula]
        self.union = UnionSchedule(tuple(self.schedules)) if len(self.schedules) > 1 else None
        self._step: int | None = None
        self._windows: list[tuple[int, int]] = []

    def windows(self, t: int) -> list[tuple[int, int]]:
        step = self.schedules[0].refresh_step(t)
        if step == self._step:
            return self._windows
        union = tuple(self.source.window(t))
        windows = [s.window_at(t) for s in self.schedules]
        expected = windows[0] if self.union is None else self.union.window_at(t)
        if union != tuple(expected):
            raise DcurError(f"the teacher data's window at step {step} is {list(union)}, the cohort's "
                            f"curricula give {list(expected)}")
        self._step, self._windows = step, windows
        return windows


_COLUMNS = ("obs_buf", "act_buf", "rew_buf", "obs2_buf", "done_buf")


class CohortSampler:
    """Every member's uniform minibatch over its teacher window joined with its own buffer.

    Member m draws `rngs[m].integers(0, total, size=B)` and takes the rows of
    `MixedSampler.sample`, in the same order. `sample(windows)` returns a `Batch` of
    (M, B, ...) tensors on `device` (rewards and dones (M, B)).
    """

    def __init__(self, teacher: TeacherData, students: Sequence[ReplayBuffer | None],
                 rngs: Sequence[np.random.Generator], batch_size: int, device: torch.device,
                 ring: int = 3) -> None:
        self.teacher = teacher
        self.students = list(students)
        self.rngs = list(rngs)
        self.members = len(self.rngs)
        self.batch_size = int(batch_size)
        self.device = torch.device(device)
        self.cpu = self.device.type == "cpu"
        for student in self.students:
            if student is not None and (student.obs_dim, student.act_dim) != (teacher.obs_dim,
                                                                               teacher.act_dim):
                raise ContinuityError(
                    f"teacher dims (obs {teacher.obs_dim}, act {teacher.act_dim}) differ from student "
                    f"buffer dims (obs {student.obs_dim}, act {student.act_dim})")
        shapes = [(teacher.obs_dim,), (teacher.act_dim,), (), (teacher.obs_dim,), ()]
        count = 1 if self.cpu else max(2, int(ring))
        self._pinned: dict[int, torch.Tensor] = {}
        self._slots = [[self._array((self.members, self.batch_size, *shape)) for shape in shapes]
                       for _ in range(count)]
        self._events: list[object | None] = [None] * count
        self._next = 0
        self.teacher_indices = np.full((self.members, self.batch_size), -1, dtype=np.int64)
        """The teacher index of every row of the latest batch (-1: the member's own data)."""

    def _array(self, shape: tuple[int, ...]) -> np.ndarray:
        if self.cpu:
            return np.empty(shape, dtype=np.float32)
        pinned = torch.empty(shape, dtype=torch.float32).pin_memory()
        array = pinned.numpy()
        self._pinned[array.ctypes.data] = pinned  # uploads copy from the pinned tensor itself
        return array

    def draw(self, windows: Sequence[tuple[int, int]]) -> list[np.ndarray]:
        """Fill the next slot with every member's rows; returns its column arrays (numpy)."""
        slot = self._next
        event = self._events[slot]
        if event is not None:
            event.synchronize()  # the upload from this slot (len(ring) updates ago) has finished
        columns = self._slots[slot]
        teacher, batch = self.teacher, self.batch_size
        draws = []
        for m, (low, high) in enumerate(windows):
            low, high = int(low), int(high)
            if low < 0 or high < low:
                raise ContinuityError(f"invalid curriculum window [{low}, {high})")
            if high > teacher.size:
                raise ContinuityError(
                    f"curriculum window [{low}, {high}) needs teacher indices up to {high - 1}, "
                    f"but only {teacher.size} have arrived")
            student = self.students[m]
            n_teacher, n_student = high - low, (0 if student is None else student.size)
            if n_teacher + n_student == 0:
                raise DcurError(f"nothing to sample: curriculum window [{low}, {high}) is empty and there "
                                "is no student data")
            j = self.rngs[m].integers(0, n_teacher + n_student, size=batch)
            draws.append((low, n_teacher, n_student, j))

        if all(n_student == 0 for _, _, n_student, _ in draws):
            # Teacher rows only (offline): one gather per column for the whole cohort.
            idx = np.concatenate([j + low for low, _, _, j in draws])
            self.teacher_indices[...] = idx.reshape(self.members, batch)
            for name, out in zip(_COLUMNS, columns, strict=True):
                np.take(getattr(teacher, name), idx, axis=0, mode="clip",
                        out=out.reshape(self.members * batch, *out.shape[2:]))
            return columns
        for m, (low, n_teacher, n_student, j) in enumerate(draws):
            student = self.students[m]
            if n_student == 0 or n_teacher == 0:
                source, idx = (teacher, j + low) if n_student == 0 else (student, j - n_teacher)
                self.teacher_indices[m] = idx if n_student == 0 else -1
                for name, out in zip(_COLUMNS, columns, strict=True):
                    np.take(getattr(source, name), idx, axis=0, out=out[m], mode="clip")
                continue
            from_teacher = j < n_teacher
            teacher_pos = np.flatnonzero(from_teacher)
            student_pos = np.flatnonzero(~from_teacher)
            t_idx = j[teacher_pos] + low
            s_idx = j[student_pos] - n_teacher
            for name, out in zip(_COLUMNS, columns, strict=True):
                out[m, teacher_pos] = getattr(teacher, name)[t_idx]
                out[m, student_pos] = getattr(student, name)[s_idx]
            self.teacher_indices[m] = -1
            self.teacher_indices[m, teacher_pos] = t_idx
        return columns

    def upload(self, columns: list[np.ndarray]) -> Batch:
        """The slot's columns as a Batch on the device (on CPU: the same memory)."""
        slot = self._next
        self._next = (self._next + 1) % len(self._slots)
        if self.cpu:
            return Batch(*(torch.from_numpy(c) for c in columns))
        tensors = [self._pinned[c.ctypes.data].to(self.device, non_blocking=True) for c in columns]
        event = torch.cuda.Event()
        event.record()
        self._events[slot] = event
        return Batch(*tensors)

    def member_batch(self, columns: list[np.ndarray], m: int) -> Batch:
        """Member m's rows of a drawn slot as a single-run Batch (CPU tensors over the same memory)."""
        return Batch(*(torch.from_numpy(c[m]) for c in columns))
