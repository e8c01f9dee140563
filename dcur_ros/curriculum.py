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

Each kind is one small class registered under its spec name in `CURRICULA`: its
parameters (a frozen dataclass), `from_values` (its parser), `spec`, `label` and
`bounds` (its window). A new curriculum is one more such class with `@register`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from fractions import Fraction
from typing import ClassVar, TypeVar

from dcur_ros.errors import CurriculumError, DcurError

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


def _counts(spec: str, values: Mapping[str, Fraction]) -> dict[str, int]:
    """The parsed values as whole counts >= 0; CurriculumError naming the first that is not."""
    counts: dict[str, int] = {}
    for key, value in values.items():
        if value < 0:
            raise CurriculumError(f"curriculum {spec!r} needs {key} >= 0, got {key}={float(value):g}")
        if value.denominator != 1:
            raise CurriculumError(f"curriculum {spec!r}: {key}={float(value):g} is not a whole count")
        counts[key] = int(value)
    return counts


class Curriculum:
    """A data curriculum C(t): the window [low, high) of teacher indices at student time t.

    A subclass is one kind of curriculum: `kind` is its spec name, `keys` its parameter
    names, `section` the group of table rows and figure panels it belongs to (None: the
    "other" rows). Use `Curriculum.parse` to build one from a spec string.
    """

    kind: ClassVar[str]
    keys: ClassVar[tuple[str, ...]] = ()
    section: ClassVar[str | None] = None

    @classmethod
    def from_values(cls, spec: str, values: Mapping[str, Fraction]) -> Curriculum:
        """The curriculum of `spec` from its parsed `values` (keys among `keys`, each at most once)."""
        raise NotImplementedError

    @property
    def spec(self) -> str:
        """The canonical spec string; `Curriculum.parse(c.spec) == c`."""
        raise NotImplementedError

    @property
    def label(self) -> str:
        """A human label in the paper's notation, for tables and plot legends."""
        raise NotImplementedError

    @property
    def order(self) -> tuple[int, int, float]:
        """Where the curriculum's row goes in a table: ascending, compared across kinds."""
        return (2, 0, 0.0)

    def bounds(self, t: int, n: int) -> tuple[int, int]:
        """[low, high) at time t >= 0 for N = n >= 0; `window` checks t and n first."""
        raise NotImplementedError

    @property
    def looks_ahead(self) -> bool:
        """Whether high(t) may pass t: the window then holds data the teacher records after its step t.

        A curriculum that never looks ahead can follow a teacher that is still running (a live
        student, docs/live.md). A kind that does not say is taken to look ahead.
        """
        return True

    def __str__(self) -> str:
        return self.spec

    def window(self, t: int, n: int) -> tuple[int, int]:
        """The eligible teacher indices [low, high) at student time t for N = n tuples.

        C_add: [max(0, t-p), min(n, t+f)); C_scale: [0, min(n, floor(c*t))); all: [0, n).
        The window may be empty (low == high), e.g. C_scale at t = 0, or C_add with
        finite p once t - p >= n (then low is clamped to high).
        """
        t, n = int(t), int(n)
        if t < 0 or n < 0:
            raise CurriculumError(f"curriculum window needs t >= 0 and n >= 0, got t={t}, n={n}")
        return self.bounds(t, n)

    @staticmethod
    def parse(spec: str) -> Curriculum:
        """Parse ``add:f=50K``, ``add:p=800K,f=0``, ``scale:c=1.1``, ``all`` or a registered kind."""
        if not isinstance(spec, str) or not spec.strip():
            raise CurriculumError("empty curriculum string (expected e.g. add:f=50K, scale:c=1.1, all)")
        text = spec.strip()
        kind, sep, rest = text.partition(":")
        kind = kind.strip().lower()
        cls = CURRICULA.get(kind)
        if cls is None:
            raise CurriculumError(f"unknown curriculum kind {kind!r} in {spec!r} (expected {_kinds()})")
        values: dict[str, Fraction] = {}
        if sep and not rest.strip() and cls.keys:
            raise CurriculumError(f"curriculum {spec!r} has no parameters after ':'")
        for item in rest.split(",") if rest.strip() else []:
            key, eq, value = item.partition("=")
            key = key.strip().lower()
            if not eq or not key:
                raise CurriculumError(f"curriculum parameter {item.strip()!r} in {spec!r} is not key=value")
            if key not in cls.keys:
                allowed = ", ".join(cls.keys) or "none"
                raise CurriculumError(
                    f"unknown key {key!r} for curriculum {kind!r} in {spec!r} (allowed: {allowed})"
                )
            if key in values:
                raise CurriculumError(f"duplicate key {key!r} in curriculum {spec!r}")
            values[key] = _parse_number(key, value)
        return cls.from_values(spec, values)


CURRICULA: dict[str, type[Curriculum]] = {}
"""Spec name -> curriculum class: what `Curriculum.parse` knows."""

C = TypeVar("C", bound=type[Curriculum])


def register(cls: C) -> C:
    """Make `cls` known to `Curriculum.parse` under `cls.kind`; DcurError if the name is taken."""
    if cls.kind in CURRICULA and CURRICULA[cls.kind] is not cls:
        raise CurriculumError(f"curriculum kind {cls.kind!r} is already registered")
    CURRICULA[cls.kind] = cls
    return cls


def _kinds() -> str:
    names = list(CURRICULA)
    return names[0] if len(names) == 1 else f"{', '.join(names[:-1])} or {names[-1]}"


@register
@dataclass(frozen=True)
class Additive(Curriculum):
    """C_add(t; p, f) = [max(0, t - p), min(N, t + f)): the teacher's data up to f steps ahead of
    the student, and (for finite p) no more than p steps behind it. p None is p = infinity."""

    kind: ClassVar[str] = "add"
    keys: ClassVar[tuple[str, ...]] = ("p", "f")
    section: ClassVar[str | None] = "Additive curricula"

    f: int
    p: int | None = None

    def __post_init__(self) -> None:
        if self.f < 0:
            raise CurriculumError(f"curriculum 'add' needs f >= 0, got f={self.f}")
        if self.p is not None and self.p < 0:
            raise CurriculumError(f"curriculum 'add' needs p >= 0, got p={self.p}")

    @classmethod
    def from_values(cls, spec: str, values: Mapping[str, Fraction]) -> Additive:
        counts = _counts(spec, values)
        if "f" not in counts:
            raise CurriculumError(f"curriculum {spec!r} is missing f (e.g. add:f=50K or add:p=800K,f=0)")
        return cls(f=counts["f"], p=counts.get("p"))

    @property
    def spec(self) -> str:
        f = _format_count(int(self.f))
        return f"add:f={f}" if self.p is None else f"add:p={_format_count(self.p)},f={f}"

    @property
    def label(self) -> str:
        f = _format_count(int(self.f))
        return f"C_add(t; f={f})" if self.p is None else f"C_add(t; p={_format_count(self.p)}, f={f})"

    @property
    def order(self) -> tuple[int, int, float]:
        return (0, int(self.p is not None), float(self.f))

    @property
    def looks_ahead(self) -> bool:
        return self.f > 0

    def bounds(self, t: int, n: int) -> tuple[int, int]:
        high = min(n, t + int(self.f))
        low = 0 if self.p is None else max(0, t - self.p)
        return min(low, high), high


@register
@dataclass(frozen=True)
class Scale(Curriculum):
    """C_scale(t; c) = [0, min(N, floor(c t))): the first c t tuples of the teacher, c > 0."""

    kind: ClassVar[str] = "scale"
    keys: ClassVar[tuple[str, ...]] = ("c",)
    section: ClassVar[str | None] = "Scale curricula"

    c: float
    # c as the exact decimal the user wrote, so floor(c * t) has no float error
    # (0.29 * 100 is 28.999... in floating point).
    _c_exact: Fraction = field(default=Fraction(0), init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        if not math.isfinite(self.c) or self.c <= 0:
            raise CurriculumError(f"curriculum 'scale' needs c > 0, got c={self.c}")
        object.__setattr__(self, "_c_exact", Fraction(repr(float(self.c))))

    @classmethod
    def from_values(cls, spec: str, values: Mapping[str, Fraction]) -> Scale:
        if "c" not in values:
            raise CurriculumError(f"curriculum {spec!r} needs c (e.g. scale:c=1.1)")
        c = values["c"]
        if c <= 0:
            raise CurriculumError(f"curriculum {spec!r} needs c > 0, got c={float(c):g}")
        return cls(c=float(c))

    @property
    def spec(self) -> str:
        return f"scale:c={float(self.c)!r}"

    @property
    def label(self) -> str:
        c = float(self.c)
        text = f"{c:.2f}" if round(c, 2) == c else f"{c:g}"
        return f"C_scale(t; c={text})"

    @property
    def order(self) -> tuple[int, int, float]:
        return (1, 0, float(self.c))

    @property
    def looks_ahead(self) -> bool:
        return self._c_exact > 1

    def bounds(self, t: int, n: int) -> tuple[int, int]:
        return 0, min(n, math.floor(self._c_exact * t))


@register
@dataclass(frozen=True)
class Whole(Curriculum):
    """All of the teacher's data at all times, [0, N): C_add(t; f=N), last of the additive rows."""

    kind: ClassVar[str] = "all"
    section: ClassVar[str | None] = "Additive curricula"

    @classmethod
    def from_values(cls, spec: str, values: Mapping[str, Fraction]) -> Whole:
        return cls()

    @property
    def spec(self) -> str:
        return "all"

    @property
    def label(self) -> str:
        return "C_add(t; f=N)"

    @property
    def order(self) -> tuple[int, int, float]:
        return (0, 0, math.inf)

    def bounds(self, t: int, n: int) -> tuple[int, int]:
        return 0, n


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
