"""What defines a student run's experiment, so that runs are pooled over seeds only when it is one.

A student's *experiment fields* (`experiment_fields`) are `env_id`, `bag` (the teacher data),
`teacher_algo`, `teacher_size`, `algo_name`, `online_percent`, every hyperparameter
(`train.<name>`, `algo.<name>`), any other top-level config entry, and `curriculum` (the
table's rows). Entries in `NON_DEFINING` never block pooling: the bookkeeping that `LearnRun`
declares (`dcur_ros.run.bookkeeping_keys`: where and how a run ran, logged and checkpointed,
none of which changes its results) and the seed. `select` keeps the runs that `--where` names.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results.run_dirs import BAG, CURRICULUM, RunData, Runs
from dcur_ros.run import LearnRun, bookkeeping_keys

ENV = "env_id"

ONLINE = "online_percent"

TEACHER_ALGO = "teacher_algo"

STUDENT_ALGO = "algo_name"

POOLED = frozenset({"seed", "train.seed"})
"""What a table's cell pools over: the seeds (older logs record the seed at the top level)."""

NON_DEFINING = (bookkeeping_keys(LearnRun) - {BAG}) | POOLED
"""Config entries that never block pooling: a student's bookkeeping, as `LearnRun` declares it
(teacher_provenance is read into teacher_algo), and the seed. The bag's path is bookkeeping of
a run, but within one report it tells the teachers' data apart: `experiment_fields` takes the
teacher run it finds there (its directory as this report reads it) or the path recorded."""

ALIASES = {
    "env": ENV, "online": ONLINE, "algo": STUDENT_ALGO, "student_algo": STUDENT_ALGO,
    "teacher": BAG, "epochs": "train.epochs", "steps_per_epoch": "train.steps_per_epoch",
}
"""Short names accepted by --group-by and --ignore."""


def canonical(value: Any) -> Any:
    """A hashable form in which equal settings compare equal (1 == 1.0, lists as tuples)."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list | tuple):
        return tuple(canonical(v) for v in value)
    if isinstance(value, Mapping):
        return tuple(sorted((str(k), canonical(v)) for k, v in value.items()))
    return json.dumps(value, sort_keys=True, default=str)


def _teacher_algo(run: RunData) -> str | None:
    provenance = run.config.get("teacher_provenance")
    if isinstance(provenance, Mapping) and provenance.get("dcur.algo"):
        return str(provenance["dcur.algo"])
    if run.teacher is not None and run.teacher.algo:
        return run.teacher.algo
    return None


def experiment_fields(run: RunData) -> dict[str, Any]:
    """Everything that defines the experiment of student `run` (see the module docstring).

    Values are as recorded (for display); `canonical` makes them comparable.
    """
    config = run.config
    fields: dict[str, Any] = {}
    env = run.env_id or (run.teacher.env_id if run.teacher is not None else None)
    fields[ENV] = env
    bag = config.get(BAG)
    if run.teacher is not None:
        fields[BAG] = str(run.teacher.path.resolve() / "bag")
    else:
        fields[BAG] = os.path.normpath(bag) if isinstance(bag, str) and bag else None
    fields[TEACHER_ALGO] = _teacher_algo(run)
    fields["teacher_size"] = config.get("teacher_size")
    fields[STUDENT_ALGO] = config.get(STUDENT_ALGO)
    fields[ONLINE] = float(config.get(ONLINE) or 0.0)
    for section in ("train", "algo"):
        values = config.get(section)
        if isinstance(values, Mapping):
            for key, value in values.items():
                fields[f"{section}.{key}"] = value
    for key, value in config.items():
        if key in fields or key in ("train", "algo", CURRICULUM) or key in NON_DEFINING:
            continue
        fields[key] = value
    curriculum = run.curriculum
    fields[CURRICULUM] = curriculum.spec if curriculum is not None else run.curriculum_spec
    return {k: v for k, v in fields.items() if k not in NON_DEFINING}


def resolve_field(name: str, known: Iterable[str]) -> str:
    """A --group-by / --ignore name as an experiment field ('batch_size' -> 'algo.batch_size')."""
    known = sorted(set(known))
    name = name.strip()
    name = ALIASES.get(name, name)
    if name in known:
        return name
    if name in NON_DEFINING:
        raise DcurError(f"{name!r} never defines an experiment; runs are pooled over it")
    candidates = [k for k in known if k.split(".", 1)[-1] == name]
    if len(candidates) == 1:
        return candidates[0]
    if len(candidates) > 1:
        raise DcurError(f"{name!r} is ambiguous: {', '.join(candidates)}")
    raise DcurError(f"unknown field {name!r}; fields: {', '.join(known)}")


def _where_value(name: str, text: str) -> Any:
    if name == CURRICULUM:
        try:
            return Curriculum.parse(text).spec
        except CurriculumError:
            return text
    try:
        return json.loads(text)
    except ValueError:
        return text


def select(runs: Runs, where: Sequence[str]) -> Runs:
    """The runs whose students match every "FIELD=VALUE[|VALUE...]" in `where` (--where).

    Values are read as JSON where they parse (10 matches 10.0), else as text;
    curriculum values as curriculum specs (add:f=1000K matches add:f=1M).
    """
    if not where:
        return runs
    students = runs.students
    fields = [experiment_fields(run) for run in students]
    known = {name for f in fields for name in f} | {ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG}
    keep = [True] * len(students)
    for condition in where:
        name, eq, values = condition.partition("=")
        if not eq or not name.strip():
            raise DcurError(f"--where needs FIELD=VALUE, got {condition!r}")
        resolved = resolve_field(name, known)
        wanted = {canonical(_where_value(resolved, v.strip())) for v in values.split("|")}
        for index, f in enumerate(fields):
            keep[index] = keep[index] and canonical(f.get(resolved)) in wanted
    chosen = [run for run, k in zip(students, keep, strict=True) if k]
    if not chosen:
        raise DcurError(f"no student run matches --where {' '.join(where)}")
    used = {id(run.teacher) for run in chosen if run.teacher is not None}
    return dataclasses.replace(runs, students=chosen, teachers=[t for t in runs.teachers if id(t) in used])
