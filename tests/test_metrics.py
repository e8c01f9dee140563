"""M1/M2, standard errors and bolding on hand-made numbers; the overlap metric."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest

from dcur_ros.appendix.overlap import (
    _balanced_minibatches,
    classifier_options,
    equalize,
    overlap,
    overlap_with_teacher,
)
from dcur_ros.buffers import TeacherData
from dcur_ros.config import TrainConfig
from dcur_ros.errors import DcurError
from dcur_ros.results.metrics import bold_mask, m1, m2, standard_error, summarize
from dcur_ros.transitions import TransitionArrays


def test_m1_uses_last_100_episodes() -> None:
    # 25 epochs x 10 episodes: epoch e scores e, so the last 100 are epochs 15..24.
    returns = np.repeat(np.arange(25, dtype=float), 10)
    assert m1(returns) == pytest.approx(np.mean(np.arange(15, 25)))
    assert m1(returns) == pytest.approx(19.5)
    assert m2(returns) == pytest.approx(12.0)
    assert m1([1.0, 2.0, 3.0]) == pytest.approx(2.0)  # fewer than 100: all of them
    assert m1(list(range(150)), last=100) == pytest.approx(99.5)
    with pytest.raises(ValueError):
        m2([])


def test_standard_error_ddof1() -> None:
    values = [1.0, 2.0, 3.0, 4.0, 5.0]
    # sample std = sqrt(2.5), SE = sqrt(2.5 / 5) = sqrt(0.5)
    assert standard_error(values) == pytest.approx(math.sqrt(0.5))
    assert summarize(values) == pytest.approx((3.0, math.sqrt(0.5)))
    assert standard_error([2.0, 2.0]) == 0.0
    assert math.isnan(standard_error([7.0]))
    mean, se = summarize([7.0])
    assert mean == 7.0 and math.isnan(se)


def test_bold_mask_examples() -> None:
    # best 10 ± 1: threshold 9. 8 ± 0.5 -> 8.5 < 9, not bold; 8.5 ± 0.6 -> 9.1, bold.
    assert bold_mask([10.0, 8.0, 8.5], [1.0, 0.5, 0.6]) == [True, False, True]
    # boundary w - x == y + z is bold (the inequality w - x > y + z does not hold)
    assert bold_mask([10.0, 8.0], [1.0, 1.0]) == [True, True]
    assert bold_mask([10.0, 7.0], [1.0, 1.0]) == [True, False]
    # the best need not come first; ties are all bold
    assert bold_mask([3.0, 5.0, 5.0], [0.0, 0.0, 0.0]) == [False, True, True]
    # nan SE counts as 0, nan mean is never bold
    assert bold_mask([10.0, 9.5, float("nan")], [float("nan"), 0.5, 1.0]) == [True, True, False]
    assert bold_mask([], []) == []
    with pytest.raises(ValueError):
        bold_mask([1.0], [])


def test_overlap_same_distribution_is_high() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((600, 5)), rng.standard_normal((600, 5))
    result = overlap(a, b, seed=1)  # the original's settings: 20 epochs, no early stopping
    assert result.overlap > 0.75
    assert 0.4 < result.val_accuracy < 0.62
    assert result.samples_per_class == 600
    assert 1 <= result.best_epoch <= result.epochs_run == 20


def test_overlap_separable_is_zero() -> None:
    rng = np.random.default_rng(0)
    a = rng.standard_normal((400, 5))
    b = rng.standard_normal((400, 5)) + 6.0
    result = overlap(a, b, seed=1)
    assert result.overlap == pytest.approx(0.0, abs=0.02)
    assert result.val_accuracy > 0.99 and result.train_accuracy > 0.99


def test_overlap_defaults_are_the_originals() -> None:
    # DanielTakeshi/DCUR spinup/teaching/overlap.py, OverlapOfflineRL: lrate 1e-4, l2reg 1e-6,
    # 20 epochs, batch_size 100 (half per class), train_frac 0.8, hidden (256, 256), raw states.
    train = TrainConfig()
    assert (train.overlap_hidden_sizes, train.overlap_lr, train.overlap_weight_decay,
            train.overlap_batch_size, train.overlap_balanced_batches, train.overlap_epochs,
            train.overlap_patience, train.overlap_val_fraction, train.overlap_standardize) == (
        (256, 256), 1e-4, 1e-6, 100, True, 20, 0, 0.2, False)
    assert classifier_options(train) == {
        "val_fraction": 0.2, "hidden": (256, 256), "lr": 1e-4, "weight_decay": 1e-6, "batch_size": 100,
        "balanced_batches": True, "max_epochs": 20, "patience": 0, "standardize": False}
    defaults = {name: p.default for name, p in inspect.signature(overlap).parameters.items()
                if p.kind is inspect.Parameter.KEYWORD_ONLY}
    assert defaults == classifier_options(train)


def test_overlap_balanced_minibatches_are_half_each_class() -> None:
    batches = _balanced_minibatches(n_train=30, batch_size=100, rng=np.random.default_rng(0))
    assert len(batches) == 1  # floor(2 * 30 / 100) = 0, but an epoch has at least one
    batches = _balanced_minibatches(n_train=480, batch_size=100, rng=np.random.default_rng(0))
    assert len(batches) == 9  # floor(960 / 100)
    for rows in batches:
        assert rows.shape == (100,)
        assert np.all(rows[:50] < 480) and np.all((rows[50:] >= 480) & (rows[50:] < 960))
    drawn = np.concatenate(batches)
    assert len(np.unique(drawn)) < len(drawn)  # drawn with replacement


def test_overlap_patience_zero_never_stops_early_and_old_settings_still_run(
        monkeypatch: pytest.MonkeyPatch) -> None:
    import torch

    import dcur_ros.appendix.overlap as overlap_module

    seen: list[dict[str, float]] = []
    real_adam = torch.optim.Adam

    def spy_adam(params, **kwargs):
        seen.append(kwargs)
        return real_adam(params, **kwargs)

    monkeypatch.setattr(overlap_module.torch.optim, "Adam", spy_adam)
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((200, 3)), rng.standard_normal((200, 3)) + 8.0
    # Separable at once: with patience the run stops soon after the first epoch; without, it runs on.
    kept = overlap(a, b, seed=2, hidden=(16,), lr=1e-2, max_epochs=12, patience=0)
    assert kept.epochs_run == 12 and kept.overlap == 0.0
    assert seen[-1] == {"lr": 1e-2, "weight_decay": 1e-6}
    # The project's earlier settings, one --set each.
    old = TrainConfig(overlap_lr=1e-3, overlap_weight_decay=0.0, overlap_batch_size=256,
                      overlap_balanced_batches=False, overlap_epochs=100, overlap_patience=5,
                      overlap_standardize=True)
    stopped = overlap(a, b, seed=2, **{**classifier_options(old), "hidden": (16,)})
    assert stopped.epochs_run < 100 and stopped.epochs_run - stopped.best_epoch == 5
    assert stopped.overlap == 0.0 and seen[-1] == {"lr": 1e-3, "weight_decay": 0.0}
    with pytest.raises(DcurError, match="batch_size >= 2"):
        overlap(a, b, batch_size=1)
    with pytest.raises(DcurError, match="overlap_batch_size >= 2"):
        TrainConfig(overlap_batch_size=1).validate()
    TrainConfig(overlap_batch_size=1, overlap_balanced_batches=False).validate()
    with pytest.raises(DcurError, match="overlap_patience"):
        TrainConfig(overlap_patience=-1).validate()
    with pytest.raises(DcurError, match="overlap_weight_decay"):
        TrainConfig(overlap_weight_decay=-1e-6).validate()


def test_overlap_is_deterministic_and_equalizes() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.standard_normal((300, 4)), rng.standard_normal((120, 4)) + 0.7
    first = overlap(a, b, seed=5, max_epochs=8, patience=2)
    second = overlap(a, b, seed=5, max_epochs=8, patience=2)
    assert first == second
    assert first.samples_per_class == 120
    x, y = equalize(a, b, np.random.default_rng(0))
    assert len(x) == len(y) == 120


def test_overlap_with_teacher_window() -> None:
    n = 200
    obs = np.zeros((n, 3))
    obs[100:] = 5.0
    arrays = TransitionArrays(
        first_index=0,
        episode=np.zeros(n, np.uint32),
        step=np.zeros(n, np.uint32),
        observations=obs,
        actions=np.zeros((n, 1)),
        rewards=np.zeros(n),
        next_observations=obs,
        terminated=np.zeros(n, bool),
        truncated=np.zeros(n, bool),
    )
    teacher = TeacherData.from_arrays(arrays)
    student = np.random.default_rng(0).normal(5.0, 0.01, size=(150, 3))
    far = overlap_with_teacher(student, teacher, (0, 100), seed=0)
    assert far.overlap < 0.05 and far.samples_per_class == 100
    with pytest.raises(DcurError):
        overlap_with_teacher(student, teacher, (0, 201))
    with pytest.raises(DcurError):
        overlap(student, np.zeros((0, 3)))
