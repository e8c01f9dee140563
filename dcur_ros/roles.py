"""Whether a field of a run (or of its loop config) defines the run's result, or is bookkeeping.

`TeachRun`, `LearnRun`, `LearnCohort` (dcur_ros.run) and `TrainConfig` (dcur_ros.config)
declare each field's role in its metadata, once; serialisation, the sweep's check of a run
directory, the report's pooling and the cohort's shared settings are all derived from it.
Bookkeeping (where a run writes, how it logs, how often it checkpoints, whether it runs over
ROS) never changes what a run computes. A field that says nothing defines the result.
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

ROLE = "dcur.role"
RESULT = "result"
BOOKKEEPING_ROLE = "bookkeeping"
RECORDED = "dcur.recorded"
"""False for a field that is not written to config.json (how this process was started: resume)."""
SHARED = "dcur.shared"
"""True for a student's field that every member of a cohort must share."""



DEFINES_RESULT = MappingProxyType({ROLE: RESULT})
SHARED_RESULT = MappingProxyType({ROLE: RESULT, SHARED: True})
BOOKKEEPING = MappingProxyType({ROLE: BOOKKEEPING_ROLE})
SHARED_BOOKKEEPING = MappingProxyType({ROLE: BOOKKEEPING_ROLE, SHARED: True})
NOT_RECORDED = MappingProxyType({ROLE: BOOKKEEPING_ROLE, RECORDED: False})
"""The metadata of a field: `field(default=..., metadata=BOOKKEEPING)`."""


def defines_result(item: dataclasses.Field) -> bool:
    return item.metadata.get(ROLE, RESULT) == RESULT


def is_recorded(item: dataclasses.Field) -> bool:
    return bool(item.metadata.get(RECORDED, True))


def is_shared(item: dataclasses.Field) -> bool:
    return bool(item.metadata.get(SHARED, False))


def bookkeeping_names(cls: type) -> tuple[str, ...]:
    """The names of the bookkeeping fields of dataclass `cls`, in declaration order."""
    return tuple(item.name for item in dataclasses.fields(cls) if not defines_result(item))
