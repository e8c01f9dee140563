"""The paper's evaluation statistics: M1, M2, standard errors and table bolding.

- M1 (Final): mean return of the last 100 test episodes of a run.
- M2 (Average): mean return of all test episodes of a run.
- Across seeds: mean of the per-run values, with the standard error of the mean
  (sample standard deviation, ddof=1, divided by sqrt(n)).
- Bolding (paper appendix, "Evaluation Performance with Standard Errors"): the best
  mean w ± x is bold, and any other y ± z is bold unless w - x > y + z.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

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


def m2(test_returns_in_order: Sequence[float] | np.ndarray) -> float:
    """M2 (Average): the mean of all test episode returns."""
    return float(np.mean(_as_array(test_returns_in_order)))


def standard_error(values: Sequence[float] | np.ndarray) -> float:
    """The standard error of the mean: std with ddof=1 over sqrt(n).

    For a single value the sample standard deviation is undefined, so this returns
    nan (not 0): one seed has no error estimate, and a 0 would look like certainty.
    `bold_mask` treats a nan standard error as 0, and tables print no "±" for it.
    """
    array = _as_array(values)
    if array.size < 2:
        return math.nan
    return float(np.std(array, ddof=1) / math.sqrt(array.size))


def summarize(values: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """(mean, standard error) of per-seed values."""
    array = _as_array(values)
    return float(np.mean(array)), standard_error(array)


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
