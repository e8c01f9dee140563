"""Teacher data continuity, replay buffers, and the curriculum-respecting mixed sampler."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dcur_ros.buffers import Batch, MixedSampler, ReplayBuffer, TeacherData
from dcur_ros.curriculum import Curriculum, CurriculumSchedule
from dcur_ros.errors import ContinuityError, DcurError
from dcur_ros.transitions import TransitionArrays

OBS, ACT = 3, 2


def make_arrays(first: int, count: int, obs_dim: int = OBS, act_dim: int = ACT) -> TransitionArrays:
    """Rows whose observation[0] and reward encode the global index (for checking draws)."""
    index = np.arange(first, first + count, dtype=np.float64)
    obs = np.repeat(index[:, None], obs_dim, axis=1)
    return TransitionArrays(
        first_index=first,
        episode=np.zeros(count, np.uint32),
        step=np.arange(count, dtype=np.uint32),
        observations=obs,
        actions=np.full((count, act_dim), 0.5),
        rewards=index.copy(),
        next_observations=obs + 1,
        terminated=(index % 10 == 9),
        truncated=(index % 10 == 4),
    )


def test_teacher_from_arrays_converts_to_float32() -> None:
    data = TeacherData.from_arrays(make_arrays(0, 20))
    assert data.size == data.n == 20 and data.full
    assert data.obs_buf.dtype == np.float32
    batch = data.rows(np.array([0, 9, 14]))
    assert isinstance(batch, Batch)
    assert all(t.dtype == torch.float32 for t in (batch.obs, batch.act, batch.rew, batch.obs2, batch.done))
    assert batch.rew.tolist() == [0.0, 9.0, 14.0]
    # done = terminated only: index 9 terminated, index 14 truncated (bootstraps).
    assert batch.done.tolist() == [0.0, 1.0, 0.0]
    assert batch.obs2[:, 0].tolist() == [1.0, 10.0, 15.0]


def test_teacher_progressive_append() -> None:
    data = TeacherData(30, OBS, ACT)
    data.append(make_arrays(0, 10))
    data.append(make_arrays(10, 0))  # an empty chunk in order is harmless
    data.append(make_arrays(10, 15))
    assert data.size == 25 and not data.full
    assert data.observations[:, 0].tolist() == list(range(25))


def test_teacher_gap_duplicate_dims_overflow() -> None:
    data = TeacherData(30, OBS, ACT)
    data.append(make_arrays(0, 10))
    with pytest.raises(ContinuityError, match="gap: expected index 10, got 12"):
        data.append(make_arrays(12, 5))
    with pytest.raises(ContinuityError, match="duplicate: expected index 10, got 5"):
        data.append(make_arrays(5, 5))
    with pytest.raises(ContinuityError, match="dims mismatch: expected obs_dim=3, act_dim=2, got obs_dim=4"):
        data.append(make_arrays(10, 5, obs_dim=4))
    with pytest.raises(ContinuityError, match="act_dim=1"):
        data.append(make_arrays(10, 5, act_dim=1))
    with pytest.raises(ContinuityError, match="overflow"):
        data.append(make_arrays(10, 21))
    assert data.size == 10  # failed appends change nothing
    with pytest.raises(ContinuityError, match="teacher data starts at index 3, not 0"):
        TeacherData.from_arrays(make_arrays(3, 5))


def test_a_hopper_sized_teacher_bag_fills_teacher_data() -> None:
    # How fast is benchmarks/bench_player_transfer.py's business (it prints from_arrays' rate).
    n, obs_dim, act_dim = 1_000_000, 11, 3
    arrays = TransitionArrays(
        first_index=0,
        episode=np.zeros(n, np.uint32),
        step=np.zeros(n, np.uint32),
        observations=np.full((n, obs_dim), 0.25),
        actions=np.full((n, act_dim), 0.5),
        rewards=np.ones(n),
        next_observations=np.full((n, obs_dim), 0.75),
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
    )
    data = TeacherData.from_arrays(arrays)
    assert data.size == n and data.full
    assert data.obs2_buf.dtype == np.float32 and float(data.obs2_buf[-1, -1]) == 0.75


def test_replay_buffer_ring_and_sample() -> None:
    buf = ReplayBuffer(OBS, ACT, capacity=5)
    with pytest.raises(DcurError):
        buf.sample(4, np.random.default_rng(0))
    for i in range(7):
        buf.add(np.full(OBS, i), np.zeros(ACT), float(i), np.full(OBS, i + 1), done=(i == 6))
    assert buf.size == 5
    assert sorted(buf.rew_buf.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    batch = buf.sample(64, np.random.default_rng(1))
    assert batch.obs.shape == (64, OBS) and batch.act.shape == (64, ACT) and batch.rew.shape == (64,)
    assert set(batch.rew.tolist()) <= {2.0, 3.0, 4.0, 5.0, 6.0}
    assert torch.equal(batch.done, (batch.rew == 6.0).float())


def fill_student(size: int, capacity: int | None = None) -> ReplayBuffer:
    buf = ReplayBuffer(OBS, ACT, capacity or size)
    for i in range(size):
        # Student rows carry negative rewards so they can never pass for teacher rows.
        buf.add(np.full(OBS, -1.0 - i), np.zeros(ACT), -1.0 - i, np.full(OBS, -i), done=False)
    return buf


CURRICULA = ["add:f=50", "add:p=80,f=0", "add:p=20,f=10", "scale:c=0.5", "scale:c=1.1", "all"]


@pytest.mark.parametrize("spec", CURRICULA)
@pytest.mark.parametrize("student_size", [0, 7])
@pytest.mark.parametrize("refresh_every", [1, 50])
def test_sampler_respects_window(spec: str, student_size: int, refresh_every: int) -> None:
    n, start, end, batch = 500, 10, 700, 32
    teacher = TeacherData.from_arrays(make_arrays(0, n))
    student = fill_student(student_size) if student_size else None
    sampler = MixedSampler(teacher, student, np.random.default_rng(123))
    schedule = CurriculumSchedule(Curriculum.parse(spec), n, start, refresh_every)
    expected = np.zeros(n)  # expected number of draws of each teacher index
    seen: set[int] = set()
    student_rows = 0
    for t in range(start, end):
        low, high = schedule.window_at(t)
        if high == low and student is None:
            with pytest.raises(DcurError, match="nothing to sample"):
                sampler.sample(batch, low, high)
            continue
        out, idx = sampler.sample(batch, low, high)
        assert len(out) == batch
        teacher_rows = idx >= 0
        assert np.all((idx[teacher_rows] >= low) & (idx[teacher_rows] < high)), (t, low, high)
        # Each row's contents match its reported source.
        assert np.array_equal(out.rew.numpy()[teacher_rows], idx[teacher_rows].astype(np.float32))
        assert np.all(out.rew.numpy()[~teacher_rows] < 0)
        student_rows += int((~teacher_rows).sum())
        expected[low:high] += batch / (high - low + student_size)
        seen.update(idx[teacher_rows].tolist())
    # Every index that was eligible long enough to expect >= 10 draws was drawn ...
    assert set(np.flatnonzero(expected >= 10).tolist()) <= seen
    assert seen <= set(np.flatnonzero(expected > 0).tolist())
    assert (student_rows > 0) == (student is not None)
    # ... and a large batch at the last window reaches all of it.
    low, high = schedule.window_at(end - 1)
    if high - low + student_size:
        _, idx = sampler.sample(50 * (high - low + student_size), low, high)
        assert set(idx[idx >= 0].tolist()) == set(range(low, high))


def test_sampler_mixes_proportionally() -> None:
    teacher = TeacherData.from_arrays(make_arrays(0, 100))
    sampler = MixedSampler(teacher, fill_student(100), np.random.default_rng(0))
    _, idx = sampler.sample(20_000, 0, 100)
    assert abs(np.mean(idx < 0) - 0.5) < 0.02
    _, idx = sampler.sample(20_000, 0, 0)
    assert np.all(idx == -1)


def test_sampler_rejects_missing_data() -> None:
    teacher = TeacherData(100, OBS, ACT)
    teacher.append(make_arrays(0, 40))
    sampler = MixedSampler(teacher, None, np.random.default_rng(0))
    sampler.sample(8, 0, 40)
    with pytest.raises(ContinuityError, match="only 40 have arrived"):
        sampler.sample(8, 0, 41)
    with pytest.raises(ContinuityError, match="invalid"):
        sampler.sample(8, 5, 4)
    only_student = MixedSampler(None, fill_student(3), np.random.default_rng(0))
    _, idx = only_student.sample(8, 0, 0)
    assert np.all(idx == -1)
    with pytest.raises(ContinuityError):
        only_student.sample(8, 0, 1)
    with pytest.raises(ContinuityError, match="differ"):
        MixedSampler(teacher, ReplayBuffer(OBS + 1, ACT, 4), np.random.default_rng(0))


def test_sampler_is_deterministic() -> None:
    teacher = TeacherData.from_arrays(make_arrays(0, 200))
    draws = []
    for _ in range(2):
        sampler = MixedSampler(teacher, fill_student(10), np.random.default_rng(7))
        draws.append(np.concatenate([sampler.sample(16, 3, 150)[1] for _ in range(5)]))
    assert np.array_equal(draws[0], draws[1])
