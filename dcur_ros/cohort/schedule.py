"""The curricula of a cohort: each member's window, and their union for the player.

All members of a cohort share the student clock, `update_after` and `update_every`,
so they refresh their windows at the same steps. One player serves the whole cohort:
at refresh step r it releases every teacher index below the largest member high,
max_m high_m(r), and never more; each member then samples only its own window.

A cohort's curricula travel as one string, the members' canonical specs joined by
";" (a character no curriculum spec contains); a single curriculum is its own spec,
so a one-member cohort talks to the player exactly as a single student does.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from dcur_ros.curriculum import Curriculum, CurriculumSchedule
from dcur_ros.errors import CurriculumError

SEPARATOR = ";"
"""Joins the curricula of a cohort in one string (PlayerInfo.curriculum, the player's parameter)."""


def parse_curricula(text: str) -> tuple[Curriculum, ...]:
    """The distinct curricula of "all;scale:c=1.1" (one or more specs joined by ';'), in order."""
    parts = [part for part in str(text).split(SEPARATOR) if part.strip()]
    if not parts:
        raise CurriculumError("empty curriculum string (expected e.g. add:f=50K, scale:c=1.1, all)")
    return unique_curricula(Curriculum.parse(part) for part in parts)


def unique_curricula(curricula: Iterable[Curriculum | str]) -> tuple[Curriculum, ...]:
    """`curricula` parsed, duplicates dropped, first occurrence order kept."""
    seen: dict[Curriculum, None] = {}
    for curriculum in curricula:
        seen.setdefault(Curriculum.parse(curriculum) if isinstance(curriculum, str) else curriculum, None)
    return tuple(seen)


def curricula_spec(curricula: Iterable[Curriculum | str]) -> str:
    """The canonical string of a cohort's curricula; one curriculum gives its own spec."""
    return SEPARATOR.join(c.spec for c in unique_curricula(curricula))


@dataclass(frozen=True)
class UnionSchedule:
    """The schedules of several curricula with one refresh clock; windows are their union.

    `window_at(t)` is (min low, max high) over the members, the range the player must
    have released by step t; `windows_at(t)` gives every member's own window.
    """

    schedules: tuple[CurriculumSchedule, ...]

    def __post_init__(self) -> None:
        if not self.schedules:
            raise CurriculumError("a union schedule needs at least one curriculum")
        first = self.schedules[0]
        for other in self.schedules[1:]:
            if (other.n, other.start_step, other.refresh_every) != (first.n, first.start_step,
                                                                     first.refresh_every):
                raise CurriculumError("the curricula of a cohort must share N, start_step and refresh_every")

    @property
    def n(self) -> int:
        return self.schedules[0].n

    @property
    def start_step(self) -> int:
        return self.schedules[0].start_step

    @property
    def refresh_every(self) -> int:
        return self.schedules[0].refresh_every

    def refresh_step(self, t: int) -> int:
        return self.schedules[0].refresh_step(t)

    def windows_at(self, t: int) -> list[tuple[int, int]]:
        return [schedule.window_at(t) for schedule in self.schedules]

    def window_at(self, t: int) -> tuple[int, int]:
        windows = self.windows_at(t)
        return min(low for low, _ in windows), max(high for _, high in windows)

    def max_high(self, t_end: int) -> int:
        return max(schedule.max_high(t_end) for schedule in self.schedules)


def union_schedule(curricula: Sequence[Curriculum], n: int, start_step: int,
                   refresh_every: int) -> CurriculumSchedule | UnionSchedule:
    """The player's schedule: the plain schedule for one curriculum, else their union."""
    schedules = tuple(CurriculumSchedule(c, n, start_step, refresh_every)
                      for c in unique_curricula(curricula))
    return schedules[0] if len(schedules) == 1 else UnionSchedule(schedules)
