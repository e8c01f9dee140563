"""The paper's state-overlap metric f_olap = 2 (1 - Acc) (appendix "Overlap Analysis").

A binary classifier (MLP 256x256 like the policy network, one scalar output) learns to
tell student states from an equal number of teacher states; Acc is its best validation
accuracy over the training epochs. Acc = 0.5 (chance) gives overlap 1 (indistinguishable
state distributions), Acc = 1 gives overlap 0 (fully separable). The classifier's
settings are TrainConfig's `overlap_*` fields (`--set overlap_lr=...`), recorded in each
run's config.json.

The teacher states come from the curriculum's eligible window at the student's epoch.
Counts are equalised as the paper says: if the window holds fewer states than the
student set, all of them are used and the student set is subsampled; otherwise the
teacher window is subsampled to the student count.

**The defaults are the original DCUR code's** (DanielTakeshi/DCUR,
`spinup/teaching/overlap.py`, class `OverlapOfflineRL`: `__init__` sets lrate 1e-4,
l2reg 1e-6, epochs 20, batch_size 100, train_frac 0.8; `compute_overlap` builds a
`Classifier` with hidden_sizes (256, 256) and Adam(lr, weight_decay); `_sample_batch`
draws half of each minibatch from each class; `_train` keeps the epoch with the best
validation accuracy and reports OverlapV = 2 (1 - AccV) of that epoch):

* 256-256 ReLU MLP, Adam with lr 1e-4 and weight decay 1e-6 (Adam's L2 term, not AdamW);
* 20 epochs and no early stopping (`patience=0`); Acc is the best validation accuracy
  of the 20;
* balanced minibatches of 100: each one is 50 student and 50 teacher states drawn
  uniformly *with replacement* from the training split, and an epoch is
  floor(2 n_train / 100) such minibatches, n_train the training states per class
  (`balanced_batches=True`);
* a per-class 80/20 train/validation split;
* raw, unscaled states (`standardize=False`).

Where this implementation still differs from that code, on purpose: one logit with a
sigmoid/BCE loss instead of two softmax outputs with cross-entropy (the paper says "the
final output is a single scalar"; a 2-way softmax is the sigmoid of the logit
difference, so both describe the same classifiers); the validation accuracy is taken
over every validation state (the original dropped the last partial minibatch); the
reported training accuracy is the whole training split's after the best epoch (the
original averaged over that epoch's minibatches); an epoch has at least one minibatch
(the original trained none when fewer than `batch_size` training states existed); and
f_olap is clipped to [0, 1] (the original reported 2 (1 - AccV) unclipped, above 1 when
the best validation accuracy was under chance; `OverlapResult.val_accuracy` keeps the
raw value).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from dcur_ros.buffers import TeacherData
from dcur_ros.config import TrainConfig
from dcur_ros.errors import DcurError


@dataclass(frozen=True)
class OverlapResult:
    """f_olap and how the classifier behind it trained."""

    overlap: float  # 2 (1 - val_accuracy), clipped to [0, 1]
    val_accuracy: float  # best validation accuracy (the Acc of the paper)
    train_accuracy: float  # training accuracy at the best epoch
    best_epoch: int  # 1-based epoch of the best validation accuracy
    epochs_run: int
    samples_per_class: int


def equalize(
    student_states: np.ndarray, teacher_states: np.ndarray, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Subsample the larger set (without replacement) to the size of the smaller."""
    n = min(len(student_states), len(teacher_states))
    if n == 0:
        raise DcurError("overlap needs student and teacher states, but one set is empty")
    if len(student_states) > n:
        student_states = student_states[np.sort(rng.choice(len(student_states), n, replace=False))]
    if len(teacher_states) > n:
        teacher_states = teacher_states[np.sort(rng.choice(len(teacher_states), n, replace=False))]
    return student_states, teacher_states


def _classifier(obs_dim: int, hidden: tuple[int, ...]) -> nn.Module:
    layers: list[nn.Module] = []
    width = obs_dim
    for size in hidden:
        layers += [nn.Linear(width, size), nn.ReLU()]
        width = size
    layers.append(nn.Linear(width, 1))
    return nn.Sequential(*layers)


def _accuracy(net: nn.Module, x: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        return float(((net(x).squeeze(-1) > 0).float() == y).float().mean())


def _balanced_minibatches(n_train: int, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One epoch of the original's minibatches, as rows of the training split.

    The training split holds the student rows [0, n_train) and then the teacher rows
    [n_train, 2 n_train). Each minibatch is batch_size // 2 rows of each class drawn
    uniformly with replacement (the original's `np.random.choice(indices, size=num)`),
    and an epoch has floor(2 n_train / batch_size) of them (at least one).
    """
    half = batch_size // 2
    count = max(1, (2 * n_train) // batch_size)
    rows = rng.integers(0, n_train, size=(count, 2, half))
    rows[:, 1] += n_train
    return list(rows.reshape(count, 2 * half))


def _shuffled_minibatches(n_rows: int, batch_size: int, rng: np.random.Generator) -> list[np.ndarray]:
    """One shuffled pass over all training rows (`balanced_batches=False`)."""
    order = rng.permutation(n_rows)
    return [order[start : start + batch_size] for start in range(0, n_rows, batch_size)]


_DEFAULTS = TrainConfig()


def classifier_options(train_cfg: TrainConfig) -> dict[str, Any]:
    """The keyword arguments of `overlap` from a run's `overlap_*` settings."""
    return {
        "val_fraction": train_cfg.overlap_val_fraction,
        "hidden": train_cfg.overlap_hidden_sizes,
        "lr": train_cfg.overlap_lr,
        "weight_decay": train_cfg.overlap_weight_decay,
        "batch_size": train_cfg.overlap_batch_size,
        "balanced_batches": train_cfg.overlap_balanced_batches,
        "max_epochs": train_cfg.overlap_epochs,
        "patience": train_cfg.overlap_patience,
        "standardize": train_cfg.overlap_standardize,
    }


def overlap(
    student_states: np.ndarray,
    teacher_states: np.ndarray,
    seed: int = 0,
    *,
    val_fraction: float = _DEFAULTS.overlap_val_fraction,
    hidden: tuple[int, ...] = _DEFAULTS.overlap_hidden_sizes,
    lr: float = _DEFAULTS.overlap_lr,
    weight_decay: float = _DEFAULTS.overlap_weight_decay,
    batch_size: int = _DEFAULTS.overlap_batch_size,
    balanced_batches: bool = _DEFAULTS.overlap_balanced_batches,
    max_epochs: int = _DEFAULTS.overlap_epochs,
    patience: int = _DEFAULTS.overlap_patience,
    standardize: bool = _DEFAULTS.overlap_standardize,
) -> OverlapResult:
    """f_olap between two state sets; counts are equalised first. Deterministic in `seed`.

    The settings default to TrainConfig's `overlap_*` fields, i.e. the original DCUR
    code's (see the module docstring; a run passes its own through
    `classifier_options`). The classifier trains for `max_epochs` epochs; with
    `patience` > 0 it stops early once the validation accuracy has not improved for
    `patience` epochs (0, the original's behaviour, never stops early). Either way Acc
    is the best validation accuracy seen and f_olap = 2 (1 - Acc). `balanced_batches`
    draws every minibatch half from each class with replacement (the original); false
    makes each epoch one shuffled pass over the training split. With `standardize`,
    states are standardised with the training split's mean and std because MuJoCo state
    components differ in scale by orders of magnitude (the original fed raw states).
    Overlap is clipped to [0, 1]: a best validation accuracy a little under chance is
    noise, not "more than full" overlap.
    """
    if balanced_batches and batch_size < 2:
        raise DcurError(f"balanced overlap minibatches need batch_size >= 2 (half per class), got "
                        f"{batch_size}")
    if batch_size < 1 or max_epochs < 1 or patience < 0:
        raise DcurError(f"overlap needs batch_size >= 1, max_epochs >= 1 and patience >= 0, got "
                        f"{batch_size}, {max_epochs}, {patience}")
    rng = np.random.default_rng(seed)
    student_states = np.asarray(student_states, dtype=np.float32)
    teacher_states = np.asarray(teacher_states, dtype=np.float32)
    if (
        student_states.ndim != 2
        or teacher_states.ndim != 2
        or student_states.shape[1] != teacher_states.shape[1]
    ):
        raise DcurError(
            "overlap needs two (n, obs_dim) state arrays, "
            f"got {student_states.shape} and {teacher_states.shape}"
        )
    student_states, teacher_states = equalize(student_states, teacher_states, rng)
    n = len(student_states)
    x_all = np.concatenate([student_states, teacher_states])
    y_all = np.concatenate([np.zeros(n, np.float32), np.ones(n, np.float32)])
    # Stratified split so both classes are equally represented in validation.
    n_val = max(1, round(val_fraction * n))
    if n - n_val < 1:
        raise DcurError(f"overlap needs at least 2 states per class, got {n}")
    val_idx, train_idx = [], []
    for offset in (0, n):
        order = rng.permutation(n) + offset
        val_idx.append(order[:n_val])
        train_idx.append(order[n_val:])
    # Training rows: the student's [0, n_train), then the teacher's [n_train, 2 n_train).
    val_idx, train_idx = np.concatenate(val_idx), np.concatenate(train_idx)
    n_train = n - n_val
    x_train, y_train = x_all[train_idx], y_all[train_idx]
    x_val, y_val = x_all[val_idx], y_all[val_idx]
    if standardize:
        mean = x_train.mean(axis=0)
        std = x_train.std(axis=0) + 1e-6
        x_train = (x_train - mean) / std
        x_val = (x_val - mean) / std

    with torch.random.fork_rng(devices=[]):
        # Seeded initialisation without disturbing the caller's global torch RNG.
        torch.manual_seed(int(rng.integers(0, 2**31 - 1)))
        net = _classifier(x_all.shape[1], hidden)
    optimizer = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    loss_fn = nn.BCEWithLogitsLoss()
    xt, yt = torch.from_numpy(np.ascontiguousarray(x_train)), torch.from_numpy(y_train)
    xv, yv = torch.from_numpy(np.ascontiguousarray(x_val)), torch.from_numpy(y_val)

    best_val, best_train, best_epoch, epoch = -1.0, 0.0, 0, 0
    for epoch in range(1, max_epochs + 1):
        net.train()
        if balanced_batches:
            batches = _balanced_minibatches(n_train, batch_size, rng)
        else:
            batches = _shuffled_minibatches(len(xt), batch_size, rng)
        for rows in batches:
            batch = torch.from_numpy(rows)
            optimizer.zero_grad()
            loss = loss_fn(net(xt[batch]).squeeze(-1), yt[batch])
            loss.backward()
            optimizer.step()
        net.eval()
        val_acc = _accuracy(net, xv, yv)
        if val_acc > best_val:
            best_val, best_train, best_epoch = val_acc, _accuracy(net, xt, yt), epoch
        elif patience and epoch - best_epoch >= patience:
            break
    return OverlapResult(
        overlap=float(np.clip(2.0 * (1.0 - best_val), 0.0, 1.0)),
        val_accuracy=best_val,
        train_accuracy=best_train,
        best_epoch=best_epoch,
        epochs_run=epoch,
        samples_per_class=n,
    )


def overlap_with_teacher(
    student_states: np.ndarray,
    teacher: TeacherData,
    window: tuple[int, int],
    seed: int = 0,
    **kwargs: object,
) -> OverlapResult:
    """f_olap between student states and the teacher states in the curriculum window [low, high).

    `kwargs` go to `overlap` (e.g. `**classifier_options(train_cfg)`).
    """
    low, high = window
    if high > teacher.size or low < 0 or high < low:
        raise DcurError(f"overlap window [{low}, {high}) is outside the {teacher.size} teacher states held")
    return overlap(student_states, teacher.obs_buf[low:high], seed, **kwargs)
