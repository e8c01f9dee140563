"""How one line names many runs: seed ranges, curriculum lists, a cohort member's directory.

The CLI (`dcur learn --seeds 90-94 --curriculum "all,scale:c=1.1"`) and experiment files
(`seeds = "90-94"`) read seeds with the same `parse_seeds`, so both accept and refuse the same.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

from dcur_ros.cohort.schedule import SEPARATOR
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError

_SEED_PART = re.compile(r"(-?\d+)(?:-(-?\d+))?")


def parse_seeds(value: str | int | Sequence[int]) -> tuple[int, ...]:
    """Seeds from "90-94", "90,91", "90-92,95", a single seed (90 or "90") or a list of ints.

    DcurError for anything else, an empty list, a range that ends below its start, or a
    seed named twice.
    """
    if isinstance(value, bool):
        raise DcurError(f"bad seeds {value!r}: seeds are integers")
    if isinstance(value, int):
        return (value,)
    if isinstance(value, list | tuple):
        if not value or not all(type(v) is int for v in value):
            raise DcurError(f"bad seeds {value!r}: use a non-empty list of integers")
        seeds = list(value)
    elif isinstance(value, str):
        seeds = []
        for part in value.replace(" ", "").split(","):
            match = _SEED_PART.fullmatch(part)
            if not match:
                raise DcurError(f"bad seeds {value!r}: use a seed (90), a range (90-94) or a list (90,91)")
            first = int(match.group(1))
            last = first if match.group(2) is None else int(match.group(2))
            if last < first:
                raise DcurError(f"bad seed range {part!r}: the end is below the start")
            seeds.extend(range(first, last + 1))
    else:
        raise DcurError(f"bad seeds {value!r}: use a list of integers or a range like \"90-94\"")
    if len(set(seeds)) != len(seeds):
        raise DcurError(f"seeds {value!r} name a seed twice")
    return tuple(seeds)


def split_curricula(text: str) -> tuple[str, ...]:
    """"all,scale:c=1.1,add:p=800K,f=0" -> ("all", "scale:c=1.1", "add:p=800K,f=0").

    Commas separate curricula, except before a bare key=value (it continues the curriculum
    before it, as f=0 in add:p=800K,f=0); ';' always separates.
    """
    specs: list[str] = []
    for group in str(text).split(SEPARATOR):
        current: list[str] = []
        for piece in (p.strip() for p in group.split(",")):
            if current and "=" in piece and ":" not in piece:
                current[-1] = f"{current[-1]},{piece}"
            elif piece:
                current.append(piece)
        specs += current
    if not specs:
        raise DcurError("empty curriculum string (expected e.g. add:f=50K, scale:c=1.1, all)")
    return tuple(specs)


def curriculum_slug(curriculum: Curriculum | str) -> str:
    """A curriculum as a directory name: scale:c=1.1 -> scale_c1.1, add:p=800K,f=0 -> add_p800K_f0."""
    spec = (Curriculum.parse(curriculum) if isinstance(curriculum, str) else curriculum).spec
    return spec.replace(":", "_").replace("=", "").replace(",", "_")


def member_name(curriculum: Curriculum | str, seed: int) -> str:
    """A cohort member's directory name: all_s90, scale_c1.1_s91, add_p800K_f0_s92."""
    return f"{curriculum_slug(curriculum)}_s{int(seed)}"
