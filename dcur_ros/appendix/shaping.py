"""Time-based reward shaping (DCUR appendix, "Time-Based Reward Shaping").

A time predictor h_psi: S -> [0, 1] is regressed (MSE) onto i / N for the teacher's
state s_i, N the size of the teacher data, so h reads as the "advancement" of a state
in the teacher's training history. A tuple (s, a, r, s') then gets the reward

* ``r + alpha * (h(s') - h(s))`` (the paper's equation; `baseline=True`),
* ``r + alpha * h(s')`` (the variant without the baseline term; `baseline=False`),
* and with `sparse=True` the teacher reward is dropped: ``0 + alpha * (...)``.

**Terminal rows get no bonus** (`zero_terminal=True`, TrainConfig's
`time_shaping_zero_terminal`), as in the original DCUR code: DanielTakeshi/DCUR,
`spinup/teaching/offline_utils.py`, `get_revised_reward` computes the bonus for the
whole minibatch and then sets ``r_extra[d == 1] = 0.0`` ("If certain tuples in the batch
have done=True, do not assign reward shaping"), before ``r = r + r_extra`` (or
``r = r_extra`` when sparse). Its `d` is the replay buffer's done flag, which SpinningUp's
loop stores as ``d = False if ep_len == max_ep_len else d``: a true terminal state, never a
time-limit cut. Here that flag is `Batch.done`, 1.0 exactly where the transition
*terminated* (truncated rows keep their bonus, their s' is a real, non-terminal state).
So a terminal row keeps its environment reward r (and with `sparse` its reward is 0).
`zero_terminal=False` shapes terminal rows too, with h(s') of the terminal state, as
the paper's equation is written.

The predictor's settings (sizes, learning rate, batch size, epochs, held-out share) are
TrainConfig's `time_predictor_*` fields (`--set time_predictor_lr=...`), recorded in each
run's config.json. Their defaults, 80 epochs at Adam lr 1e-4, are the original's
(`bash/train_predictor_time.sh` runs `noise_predictor.py --epochs 80`, whose
`Adam(..., lr=1e-4)` trains the predictor).

`RewardShaper.shape` rewrites *every* row of a minibatch, teacher tuples and the
student's own online tuples alike: the mixed sampler draws both into one batch, and
shaping only part of it would mix two reward scales in one critic.

Randomness: `train_time_predictor` draws its weight initialisation and its shuffling
from `seed` alone (initialisation inside `torch.random.fork_rng`, shuffles from its own
`torch.Generator`), so it leaves the global torch RNG stream of the run untouched.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
from torch import nn

from dcur_ros.algos.nets import mlp
from dcur_ros.buffers import Batch, TeacherData
from dcur_ros.config import TrainConfig
from dcur_ros.errors import DcurError

_DEFAULTS = TrainConfig()


class TimePredictor(nn.Module):
    """h_psi(s) in [0, 1]: an MLP (ReLU) with a sigmoid output on standardised states.

    The state mean and std (buffers `obs_mean`, `obs_std`) are set from the training
    states by `train_time_predictor`. `train_mse` and `val_mse` are filled in after
    training (`val_mse` is NaN when nothing was held out).
    """

    def __init__(self, obs_dim: int,
                 hidden_sizes: tuple[int, ...] = _DEFAULTS.time_predictor_hidden_sizes) -> None:
        super().__init__()
        if obs_dim < 1:
            raise DcurError(f"time predictor obs_dim must be >= 1, got {obs_dim}")
        if not hidden_sizes or any(int(h) <= 0 for h in hidden_sizes):
            raise DcurError(f"time predictor hidden sizes must be positive integers, got {hidden_sizes}")
        self.obs_dim = int(obs_dim)
        self.net = mlp([self.obs_dim, *(int(h) for h in hidden_sizes), 1], nn.ReLU, nn.Sigmoid)
        self.register_buffer("obs_mean", torch.zeros(self.obs_dim))
        self.register_buffer("obs_std", torch.ones(self.obs_dim))
        self.train_mse = math.nan
        self.val_mse = math.nan

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """h(obs) for a (B, obs_dim) batch: a (B,) tensor in [0, 1]."""
        return self.net((obs - self.obs_mean) / self.obs_std).squeeze(-1)

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """h(obs) for a (B, obs_dim) numpy array, as float32 numpy (no gradient)."""
        with torch.no_grad():
            return self(torch.as_tensor(np.asarray(obs, dtype=np.float32))).numpy()


def time_labels(size: int, n: int) -> np.ndarray:
    """The regression targets i / n of the first `size` teacher states (float32)."""
    return (np.arange(size, dtype=np.float64) / n).astype(np.float32)


def train_time_predictor(
    teacher: TeacherData,
    epochs: int = _DEFAULTS.time_predictor_epochs,
    batch_size: int = _DEFAULTS.time_predictor_batch_size,
    lr: float = _DEFAULTS.time_predictor_lr,
    seed: int = 0,
    val_fraction: float = _DEFAULTS.time_predictor_val_fraction,
    hidden_sizes: tuple[int, ...] = _DEFAULTS.time_predictor_hidden_sizes,
) -> TimePredictor:
    """Fit h(s_i) ~ i / N by MSE on the teacher states held (rows [0, teacher.size)).

    N is `teacher.n`, the full size of the teacher data. A random `val_fraction` of the
    states is held out for `val_mse`. The settings default to TrainConfig's
    `time_predictor_*` fields (a run passes its own through `make_time_shaper`).
    Deterministic given `seed` (and torch's thread count); the global torch RNG is left
    as it was.
    """
    if epochs < 1 or batch_size < 1:
        raise DcurError(f"time predictor epochs and batch_size must be >= 1, got {epochs}, {batch_size}")
    if not lr > 0:
        raise DcurError(f"time predictor lr must be > 0, got {lr}")
    if not 0 <= val_fraction < 1:
        raise DcurError(f"time predictor val_fraction must be in [0, 1), got {val_fraction}")
    size = teacher.size
    if size < 2:
        raise DcurError(f"time predictor needs at least 2 teacher states, got {size}")

    states = torch.from_numpy(np.ascontiguousarray(teacher.observations, dtype=np.float32))
    labels = torch.from_numpy(time_labels(size, teacher.n))
    generator = torch.Generator().manual_seed(int(seed))
    perm = torch.randperm(size, generator=generator)
    n_val = min(size - 1, round(val_fraction * size))
    val_idx, train_idx = perm[:n_val], perm[n_val:]

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        model = TimePredictor(teacher.obs_dim, hidden_sizes)
    train_states = states[train_idx]
    model.obs_mean.copy_(train_states.mean(dim=0))
    model.obs_std.copy_(train_states.std(dim=0, unbiased=False).clamp_min(1e-6))
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    n_train = train_idx.shape[0]
    model.train()
    for _ in range(epochs):
        order = train_idx[torch.randperm(n_train, generator=generator)]
        for start in range(0, n_train, batch_size):
            rows = order[start : start + batch_size]
            loss = torch.mean((model(states[rows]) - labels[rows]) ** 2)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    model.eval()
    model.train_mse = _mse(model, states[train_idx], labels[train_idx])
    model.val_mse = _mse(model, states[val_idx], labels[val_idx]) if n_val else math.nan
    return model


def _mse(model: TimePredictor, states: torch.Tensor, labels: torch.Tensor, chunk: int = 65536) -> float:
    total = 0.0
    with torch.no_grad():
        for start in range(0, states.shape[0], chunk):
            err = model(states[start : start + chunk]) - labels[start : start + chunk]
            total += float(torch.sum(err.double() ** 2))
    return total / max(1, states.shape[0])


class RewardShaper:
    """Rewrites a minibatch's rewards with a time predictor (see the module docstring).

    `alpha` > 0 scales the bonus; `baseline` subtracts h(s); `sparse` drops the
    environment reward; `zero_terminal` (the original's behaviour) gives terminal rows
    (done = 1) no bonus. Every row of the batch is rewritten.
    """

    def __init__(self, predictor: TimePredictor, alpha: float, baseline: bool = True,
                 sparse: bool = False, zero_terminal: bool = True) -> None:
        if not (alpha > 0 and math.isfinite(alpha)):
            raise DcurError(f"time shaping alpha must be a finite number > 0, got {alpha}")
        self.predictor = predictor.eval()
        self.alpha = float(alpha)
        self.baseline = bool(baseline)
        self.sparse = bool(sparse)
        self.zero_terminal = bool(zero_terminal)

    def bonus(self, obs: torch.Tensor, obs2: torch.Tensor) -> torch.Tensor:
        """alpha * (h(obs2) - h(obs)), or alpha * h(obs2) without the baseline (float32, (B,))."""
        with torch.no_grad():
            if not self.baseline:
                return self.alpha * self.predictor(obs2)
            h = self.predictor(torch.cat([obs, obs2], dim=0))
            count = obs.shape[0]
            return self.alpha * (h[count:] - h[:count])

    def shape(self, batch: Batch) -> Batch:
        """A copy of `batch` with the shaped reward (the other tensors are shared).

        With `zero_terminal` the bonus is 0 where `batch.done` is 1 (terminated), the
        original's ``r_extra[d == 1] = 0.0``.
        """
        bonus = self.bonus(batch.obs, batch.obs2).to(batch.rew.dtype)
        if self.zero_terminal:
            bonus = torch.where(batch.done.reshape(bonus.shape) == 1, torch.zeros_like(bonus), bonus)
        rew = bonus if self.sparse else batch.rew + bonus
        return dataclasses.replace(batch, rew=rew)


def make_time_shaper(teacher: TeacherData, train_cfg: TrainConfig) -> RewardShaper:
    """Train a time predictor on the whole teacher data and wrap it in a `RewardShaper`.

    Every setting comes from `train_cfg`: `time_shaping_alpha`, `time_shaping_baseline`,
    `time_shaping_sparse`, `time_shaping_zero_terminal`, the `time_predictor_*` fields,
    and `seed`. Raises DcurError
    when the teacher data has not fully arrived (over ROS it comes progressively, but h
    needs all N states up front).
    """
    if teacher.size < teacher.n:
        raise DcurError(
            f"time-predictor shaping needs the whole teacher data up front (have {teacher.size} of "
            f"{teacher.n} transitions); use --in-process"
        )
    predictor = train_time_predictor(
        teacher,
        epochs=train_cfg.time_predictor_epochs,
        batch_size=train_cfg.time_predictor_batch_size,
        lr=train_cfg.time_predictor_lr,
        seed=train_cfg.seed,
        val_fraction=train_cfg.time_predictor_val_fraction,
        hidden_sizes=train_cfg.time_predictor_hidden_sizes,
    )
    return RewardShaper(predictor, train_cfg.time_shaping_alpha,
                        baseline=train_cfg.time_shaping_baseline, sparse=train_cfg.time_shaping_sparse,
                        zero_terminal=train_cfg.time_shaping_zero_terminal)
