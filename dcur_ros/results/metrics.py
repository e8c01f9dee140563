"""The paper's evaluation statistics: M1, M2, standard errors and table bolding.

- M1 (Final): mean return of the last 100 test episodes of a run.
- M2 (Average): mean return of all test episodes of a run.
- Across seeds: mean of the per-run values, with the standard error of the mean
  (sample standard deviation, ddof=1, divided by sqrt(n)).
- Conventions: `PAPER` (the above) or `DCUR_CODE`, what DCUR's own plot scripts
  (spinup/teaching/plot_paper.py) computed: M2 without the first 3 epochs
  (`np.mean(perf[3:])`) and the SE with the population std (`np.std`, ddof=0).
- Bolding (paper appendix, "Evaluation Performance with Standard Errors"): the best
  mean w ± x is bold, and any other y ± z is bold unless w - x > y + z.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dcur_ros.errors import DcurError

M1_LAST_EPISODES = 100
"""10 test episodes after each epoch, so M1 covers the last 10 epochs."""


def _as_array(values: Sequence[float] | np.ndarray) -> np.ndarray:
    array = np.asarray(values, dtype=np.float64).ravel()
    if array.size == 0:
        raise ValueError("no values")
    return array


def m1(test_returns_in_order: Sequence[float] | np.ndarray, last: int = M1_LAST_EPISODES) -> float:
    """M1 (Final): the mean of the last `last` test episode returns (all of them if fewer)."""
    returns = _as_array(test_returns_in_order)
    return float(np.mean(returns[-last:]))


def m2(
    test_returns_in_order: Sequence[float] | np.ndarray,
    epochs: Sequence[int] | np.ndarray | None = None,
    skip_epochs: int = 0,
) -> float:
    """M2 (Average): the mean of all test episode returns.

    With `skip_epochs` > 0, the episodes of the first `skip_epochs` distinct epochs
    (`epochs` gives each episode's epoch) are left out, as DCUR's plot scripts did.
    """
    returns = _as_array(test_returns_in_order)
    if skip_epochs <= 0:
        return float(np.mean(returns))
    if epochs is None:
        raise ValueError("m2 with skip_epochs needs each episode's epoch")
    epoch_of = np.asarray(epochs).ravel()
    if epoch_of.size != returns.size:
        raise ValueError(f"{returns.size} returns but {epoch_of.size} epochs")
    distinct = np.unique(epoch_of)
    if distinct.size <= skip_epochs:
        raise DcurError(f"M2 skips the first {skip_epochs} epochs, but the run has only {distinct.size}")
    return float(np.mean(returns[epoch_of >= distinct[skip_epochs]]))


def standard_error(values: Sequence[float] | np.ndarray, ddof: int = 1) -> float:
    """The standard error of the mean: std with `ddof` (1: the sample std) over sqrt(n).

    For a single value the sample standard deviation is undefined, so this returns
    nan (not 0): one seed has no error estimate, and a 0 would look like certainty.
    `bold_mask` treats a nan standard error as 0, and tables print no "±" for it.
    """
    array = _as_array(values)
    if array.size < 2:
        return math.nan
    return float(np.std(array, ddof=ddof) / math.sqrt(array.size))


def summarize(values: Sequence[float] | np.ndarray, ddof: int = 1) -> tuple[float, float]:
    """(mean, standard error) of per-seed values."""
    array = _as_array(values)
    return float(np.mean(array)), standard_error(array, ddof)


@dataclass(frozen=True)
class Conventions:
    """How M2 and standard errors are computed (M1 is the last 100 test episodes in both)."""

    name: str
    m2_skip_epochs: int
    """M2 leaves out the test episodes of this many first epochs."""
    ddof: int
    """Delta degrees of freedom of the std in SE = std / sqrt(n)."""
    description: str

    def m1(self, returns: Sequence[float] | np.ndarray) -> float:
        return m1(returns)

    def m2(self, returns: Sequence[float] | np.ndarray, epochs: Sequence[int] | np.ndarray) -> float:
        return m2(returns, epochs, self.m2_skip_epochs)

    def summarize(self, values: Sequence[float] | np.ndarray) -> tuple[float, float]:
        return summarize(values, self.ddof)


PAPER = Conventions(
    "paper", 0, 1,
    "M1 = mean of the last 100 test episodes, M2 = mean of all test episodes, per run; "
    "mean over seeds with SE = sample std (ddof=1) / sqrt(n)",
)
DCUR_CODE = Conventions(
    "dcur-code", 3, 0,
    "as DCUR's plot scripts: M1 = mean of the last 100 test episodes, M2 = mean of the test "
    "episodes after the first 3 epochs, per run; mean over seeds with SE = std (ddof=0) / sqrt(n)",
)
CONVENTIONS = {c.name: c for c in (PAPER, DCUR_CODE)}


def conventions(name: str | Conventions) -> Conventions:
    """The Conventions called `name` ('paper' or 'dcur-code')."""
    if isinstance(name, Conventions):
        return name
    try:
        return CONVENTIONS[name]
    except KeyError:
        raise DcurError(f"unknown conventions {name!r} (expected {' or '.join(CONVENTIONS)})") from None


def bold_mask(means: Sequence[float], ses: Sequence[float]) -> list[bool]:
    """Which entries the paper would bold: the best, and all within overlapping errors.

    With the best (largest) mean w ± x, an entry y ± z is bold unless w - x > y + z;
    the boundary w - x == y + z is therefore bold. nan standard errors count as 0;
    nan means are never bold.
    """
    if len(means) != len(ses):
        raise ValueError(f"{len(means)} means but {len(ses)} standard errors")
    m = np.asarray(means, dtype=np.float64)
    s = np.nan_to_num(np.asarray(ses, dtype=np.float64), nan=0.0)
    if m.size == 0 or np.all(np.isnan(m)):
        return [False] * int(m.size)
    best = int(np.nanargmax(m))
    threshold = m[best] - s[best]
    return [bool(not np.isnan(y) and not (threshold > y + z)) for y, z in zip(m, s, strict=True)]
