"""Data curricula: which teacher indices a student may sample at time t.

This is the one definition of a curriculum. The in-process student loop, the ROS
player node and the reports all parse the same spec strings with `Curriculum.parse`
and compute windows with `Curriculum.window`, so they cannot disagree.

Spec strings (values accept K = 1e3 and M = 1e6 suffixes, case-insensitive):

- ``add:f=50K``          C_add(t; f)    = [0, min(N, t + f))
- ``add:p=800K,f=0``     C_add(t; p, f) = [max(0, t - p), min(N, t + f))
- ``scale:c=1.1``        C_scale(t; c)  = [0, min(N, floor(c * t)))
- ``all``                the whole teacher data at all times, [0, N)
  (the paper's C_add(t; f=1M) "final buffer" setting for N = 1M)

Windows are half-open ``[low, high)`` index ranges into the teacher data. The paper
writes them with inclusive bounds; with 0-based indices and ``high = t + f`` the
half-open form gives exactly ``t + f`` eligible tuples for p = infinity, and C_scale
with c = 1 gives the ``t`` tuples the teacher had collected before its step t
("concurrent"), which is the reading that makes C_add(t; f=0) equal C_scale(t; c=1),
as the paper states.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from fractions import Fraction

from dcur_ros.errors import CurriculumError, DcurError

KINDS = ("add", "scale", "all")
_KEYS = {"add": ("p", "f"), "scale": ("c",), "all": ()}
_SUFFIX = {"": 1, "k": 1_000, "m": 1_000_000}
_NUMBER = re.compile(r"^([+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)([kKmM]?)$")


def _parse_number(key: str, text: str) -> Fraction:
    """A decimal with an optional K/M suffix, parsed exactly (no float rounding)."""
    match = _NUMBER.match(text.strip())
    if not match:
        raise CurriculumError(f"curriculum value {key}={text!r} is not a number")
    return Fraction(match.group(1)) * _SUFFIX[match.group(2).lower()]


def _format_count(value: int) -> str:
    """50000 -> '50K', 1000000 -> '1M', 1500 -> '1500' (exact, so it round-trips)."""
    if value != 0 and value % 1_000_000 == 0:
        return f"{value // 1_000_000}M"
    if value != 0 and value % 1_000 == 0:
        return f"{value // 1_000}K"
    return str(value)


@dataclass(frozen=True)
class Curriculum:
    """A data curriculum C(t): `kind` is 'add', 'scale' or 'all'.

    For 'add', `f` is required and `p` is None for "from index 0" (p = infinity).
    For 'scale', `c` > 0 is required. Use `Curriculum.parse` to build one from a spec.
    """

    kind: str
    p: int | None = None
    f: int | None = None
    c: float | None = None
    # c as the exact decimal the user wrote, so floor(c * t) has no float error
    # (0.29 * 100 is 28.999... in floating point).
    _c_exact: Fraction | None = field(default=None, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise CurriculumError(f"unknown curriculum kind {self.kind!r} (expected add, scale or all)")
        if self.kind == "add":
            if self.f is None:
                raise CurriculumError("curriculum 'add' needs f (e.g. add:f=50K)")
            if self.f < 0:
                raise CurriculumError(f"curriculum 'add' needs f >= 0, got f={self.f}")
            if self.p is not None and self.p < 0:
                raise CurriculumError(f"curriculum 'add' needs p >= 0, got p={self.p}")
            if self.c is not None:
                raise CurriculumError("curriculum 'add' takes p and f, not c")
        elif self.kind == "scale":
            if self.c is None:
                raise CurriculumError("curriculum 'scale' needs c (e.g. scale:c=1.1)")
            if not math.isfinite(self.c) or self.c <= 0:
                raise CurriculumError(f"curriculum 'scale' needs c > 0, got c={self.c}")
            if self.p is not None or self.f is not None:
                raise CurriculumError("curriculum 'scale' takes c, not p or f")
            object.__setattr__(self, "_c_exact", Fraction(repr(float(self.c))))
        elif self.p is not None or self.f is not None or self.c is not None:
            raise CurriculumError("curriculum 'all' takes no parameters")

    @classmethod
    def parse(cls, spec: str) -> Curriculum:
        """Parse ``add:f=50K``, ``add:p=800K,f=0``, ``scale:c=1.1`` or ``all``."""
        if not isinstance(spec, str) or not spec.strip():
            raise CurriculumError("empty curriculum string (expected e.g. add:f=50K, scale:c=1.1, all)")
        text = spec.strip()
        kind, sep, rest = text.partition(":")
        kind = kind.strip().lower()
        if kind not in KINDS:
            raise CurriculumError(
                f"unknown curriculum kind {kind!r} in {spec!r} (expected add, scale or all)"
            )
        values: dict[str, Fraction] = {}
        if sep and not rest.strip() and kind != "all":
            raise CurriculumError(f"curriculum {spec!r} has no parameters after ':'")
        for item in rest.split(",") if rest.strip() else []:
            key, eq, value = item.partition("=")
            key = key.strip().lower()
            if not eq or not key:
                raise CurriculumError(f"curriculum parameter {item.strip()!r} in {spec!r} is not key=value")
            if key not in _KEYS[kind]:
                allowed = ", ".join(_KEYS[kind]) or "none"
                raise CurriculumError(
                    f"unknown key {key!r} for curriculum {kind!r} in {spec!r} (allowed: {allowed})"
                )
            if key in values:
                raise CurriculumError(f"duplicate key {key!r} in curriculum {spec!r}")
            values[key] = _parse_number(key, value)

        if kind == "all":
            return cls("all")
        if kind == "scale":
            if "c" not in values:
                raise CurriculumError(f"curriculum {spec!r} needs c (e.g. scale:c=1.1)")
            c = values["c"]
            if c <= 0:
                raise CurriculumError(f"curriculum {spec!r} needs c > 0, got c={float(c):g}")
            return cls("scale", c=float(c))
        counts: dict[str, int] = {}
        for key, value in values.items():
            if value < 0:
                raise CurriculumError(f"curriculum {spec!r} needs {key} >= 0, got {key}={float(value):g}")
            if value.denominator != 1:
                raise CurriculumError(f"curriculum {spec!r}: {key}={float(value):g} is not a whole count")
            counts[key] = int(value)
        if "f" not in counts:
            raise CurriculumError(f"curriculum {spec!r} is missing f (e.g. add:f=50K or add:p=800K,f=0)")
        return cls("add", p=counts.get("p"), f=counts["f"])

    @property
    def spec(self) -> str:
        """The canonical spec string; `Curriculum.parse(c.spec) == c`."""
        if self.kind == "all":
            return "all"
        if self.kind == "scale":
            return f"scale:c={float(self.c)!r}"
        f = _format_count(int(self.f))
        return f"add:f={f}" if self.p is None else f"add:p={_format_count(self.p)},f={f}"

    def __str__(self) -> str:
        return self.spec

    @property
    def label(self) -> str:
        """A human label in the paper's notation, for tables and plot legends."""
        if self.kind == "all":
            return "C_add(t; f=N)"
        if self.kind == "scale":
            c = float(self.c)
            text = f"{c:.2f}" if round(c, 2) == c else f"{c:g}"
            return f"C_scale(t; c={text})"
        f = _format_count(int(self.f))
        return f"C_add(t; f={f})" if self.p is None else f"C_add(t; p={_format_count(self.p)}, f={f})"

    def window(self, t: int, n: int) -> tuple[int, int]:
        """The eligible teacher indices [low, high) at student time t for N = n tuples.

        C_add: [max(0, t-p), min(n, t+f)); C_scale: [0, min(n, floor(c*t))); all: [0, n).
        The window may be empty (low == high), e.g. C_scale at t = 0, or C_add with
        finite p once t - p >= n (then low is clamped to high).
        """
        t, n = int(t), int(n)
        if t < 0 or n < 0:
            raise CurriculumError(f"curriculum window needs t >= 0 and n >= 0, got t={t}, n={n}")
        if self.kind == "all":
            return 0, n
        if self.kind == "scale":
            return 0, min(n, math.floor(self._c_exact * t))
        high = min(n, t + int(self.f))
        low = 0 if self.p is None else max(0, t - self.p)
        return min(low, high), high


@dataclass(frozen=True)
class CurriculumSchedule:
    """The window a student uses at each gradient step, refreshed every `refresh_every` steps.

    ``window_at(t) = curriculum.window(r, n)`` with
    ``r = start_step + refresh_every * floor((t - start_step) / refresh_every)``.

    Why: the student clock starts at t = update_after = 1000 (paper, appendix
    "Additional Experiment Details": the student does the same number of gradient
    updates as an online agent that first takes 1000 random steps), and DCUR's
    reference code (SpinningUp-style loop) recomputes the curriculum window only when
    it starts a block of update_every = 50 gradient steps, using that window for the
    whole block. ``refresh_every=1`` gives the exact per-step window of the formulas.
    Steps before `start_step` use the window at max(0, r).
    """

    curriculum: Curriculum
    n: int
    start_step: int = 1000
    refresh_every: int = 50

    def __post_init__(self) -> None:
        if self.n < 0:
            raise CurriculumError(f"curriculum schedule needs n >= 0, got n={self.n}")
        if self.start_step < 0:
            raise CurriculumError(f"curriculum schedule needs start_step >= 0, got {self.start_step}")
        if self.refresh_every < 1:
            raise CurriculumError(f"curriculum schedule needs refresh_every >= 1, got {self.refresh_every}")

    def refresh_step(self, t: int) -> int:
        """The step r whose window is in force at step t."""
        r = self.start_step + self.refresh_every * ((int(t) - self.start_step) // self.refresh_every)
        return max(0, r)

    def window_at(self, t: int) -> tuple[int, int]:
        """The eligible teacher indices [low, high) for the gradient step at time t."""
        return self.curriculum.window(self.refresh_step(t), self.n)

    def refresh_steps(self, t_end: int, t_begin: int | None = None) -> Iterator[int]:
        """The steps in [t_begin, t_end) at which the window changes (t_begin = start_step)."""
        begin = self.start_step if t_begin is None else int(t_begin)
        r = self.refresh_step(begin)
        if r < begin:
            yield begin
            r += self.refresh_every
        while r < t_end:
            yield r
            r += self.refresh_every

    def max_high(self, t_end: int) -> int:
        """The largest window end needed for steps before t_end: data the student must have."""
        if t_end <= self.start_step:
            return self.window_at(self.start_step)[1]
        return self.window_at(t_end - 1)[1]


def online_interval(online_percent: float) -> int:
    """Gradient updates per online step for X% online (paper: one step every 100 / X updates)."""
    if not 0 < online_percent <= 100:
        raise DcurError(f"online percentage must be in (0, 100], got {online_percent}")
    return max(1, round(100.0 / online_percent))
