"""Student runs arranged into tables, as in the paper: cells of seeds, column groups, row blocks.

`plan` splits students into tables: runs that would share a table must agree on every
experiment field (`dcur_ros.results.identity`) except curriculum and seed, unless `group_by`
names the fields to split by. `env_id` in `group_by` becomes the column groups (Table I of
the paper), `online_percent` the row blocks (the paper's online table), any other field one
table per distinct value (`teacher_algo`, `algo_name`: the cross-algorithm tables).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError, DcurError
from dcur_ros.results.identity import (
    ENV,
    ONLINE,
    STUDENT_ALGO,
    TEACHER_ALGO,
    canonical,
    experiment_fields,
    resolve_field,
)
from dcur_ros.results.run_dirs import BAG, CURRICULUM, RunData, Runs, display_path

_SPLIT_ORDER = (ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG)
"""Fields tried first when suggesting a --group-by."""


def _show(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return repr(value)
    if isinstance(value, str):
        return repr(value)
    return json.dumps(value, default=str) if isinstance(value, list | dict) else repr(value)


@dataclass
class Cell:
    """The runs of one curriculum within one column group and one row block: one per seed."""

    curriculum: str | None
    label: str
    section: str | None
    """The curriculum's `section`: the rows and figure panels it is grouped with."""
    runs: list[RunData]


@dataclass
class ColumnGroup:
    """One column group of a table (an environment): its cells and its teacher."""

    name: str
    value: Any
    blocks: dict[Any, list[Cell]]
    """Row block value (the online %, or None) -> cells in row order."""
    teacher: RunData | None


@dataclass
class TablePlan:
    """The runs of one table, arranged as in the paper."""

    title: str
    split: dict[str, Any]
    """The table's values of the fields that split tables."""
    columns: list[ColumnGroup]
    block_field: str | None
    """ONLINE when the online % makes row blocks (bolding is then per block), else None."""
    common: dict[str, Any]
    """Fields with one value in the whole table."""
    varying: dict[str, dict[str, Any]]
    """Fields that differ between column groups or blocks: field -> {group or block: value}."""
    runs: Runs = field(repr=False)

    @property
    def block_values(self) -> list[Any]:
        values = {v for c in self.columns for v in c.blocks}
        return sorted(values, key=sort_key)

    def row_keys(self, block: Any) -> list[tuple[str | None, str, str | None]]:
        """(curriculum, label, section) of the table's rows in `block`, in the paper's order."""
        seen: dict[Any, tuple[str | None, str, str | None]] = {}
        for column in self.columns:
            for cell in column.blocks.get(block, []):
                seen.setdefault(cell.curriculum, (cell.curriculum, cell.label, cell.section))
        return sorted(seen.values(), key=lambda key: _curriculum_order(key[0]))


def sort_key(value: Any) -> tuple[int, Any]:
    if value is None:
        return (0, "")
    if isinstance(value, int | float) and not isinstance(value, bool):
        return (1, float(value))
    return (2, str(value))


def _curriculum_order(spec: str | None) -> tuple:
    """Each curriculum's `order` (additive by (p set, f), 'all' last among them, then scale by c),
    then specs that do not parse."""
    try:
        curriculum = Curriculum.parse(spec) if spec else None
    except CurriculumError:
        curriculum = None
    if curriculum is None:
        return (3, 0, 0.0, str(spec))
    return (*curriculum.order, "")


TEACHER_DATA_FIELDS = frozenset({ENV, BAG, "teacher_size"})
"""What may differ between the column groups (environments) of one table: the teacher data."""


def _group_violations(fields: list[dict[str, Any]], keys: Sequence[str],
                      skip: set[str]) -> dict[str, dict[Any, int]]:
    """Fields (not in `skip`) that vary among runs with equal `keys`: field -> value -> a run index."""
    groups: dict[tuple, list[int]] = {}
    for index, f in enumerate(fields):
        groups.setdefault(tuple(canonical(f.get(k)) for k in keys), []).append(index)
    varying: dict[str, dict[Any, int]] = {}
    for members in groups.values():
        names = {name for i in members for name in fields[i]}
        for name in sorted(names - skip):
            values: dict[Any, int] = {}
            for i in members:
                values.setdefault(canonical(fields[i].get(name)), i)
            if len(values) > 1:
                merged = varying.setdefault(name, {})
                for value, i in values.items():
                    merged.setdefault(value, i)
    return varying


def _violations(fields: list[dict[str, Any]], keys: Sequence[str],
                skip: set[str]) -> dict[str, dict[Any, int]]:
    """What stops `keys` from arranging the runs into tables, as field -> value -> a run index.

    Within one table (equal values of the keys other than env_id and online_percent)
    every field must agree, except the teacher data between column groups when env_id
    is a key and the online % between row blocks when online_percent is; within one
    column group and block (equal values of all keys) everything but curriculum and
    seed must agree.
    """
    table_keys = [k for k in keys if k not in (ENV, ONLINE)]
    table_skip = set(skip) | set(keys)
    if ENV in keys:
        table_skip |= TEACHER_DATA_FIELDS
    varying = _group_violations(fields, table_keys, table_skip)
    for name, values in _group_violations(fields, keys, set(skip) | set(keys)).items():
        merged = varying.setdefault(name, {})
        for value, i in values.items():
            merged.setdefault(value, i)
    return varying


def _split_order(varying: Mapping[str, Any]) -> list[str]:
    return [f for f in _SPLIT_ORDER if f in varying] + sorted(f for f in varying if f not in _SPLIT_ORDER)


def _suggest(fields: list[dict[str, Any]], keys: list[str], skip: set[str]) -> list[str]:
    """Greedily add fields to `keys` until the runs arrange into tables."""
    suggestion = list(keys)
    while True:
        varying = _violations(fields, suggestion, skip)
        if not varying:
            return suggestion
        suggestion.append(_split_order(varying)[0])


def plan(runs: Runs, group_by: Sequence[str] = (), ignore: Sequence[str] = ()) -> list[TablePlan]:
    """Arrange the students of `runs` into tables; DcurError if runs that would share a table differ.

    Runs that would share a table must agree on every experiment field except
    curriculum and seed, the fields in `group_by` and those in `ignore`. `env_id` in
    `group_by` makes column groups, which may differ in their teacher data (env_id,
    bag, teacher_size) but nothing else; `online_percent` makes row blocks; any other
    field splits tables. Two runs of one experiment with the same seed are an error too.
    """
    students = runs.students
    fields = [experiment_fields(run) for run in students]
    known = {name for f in fields for name in f} | {ENV, ONLINE, TEACHER_ALGO, STUDENT_ALGO, BAG}
    keys: list[str] = []
    for name in group_by:
        resolved = resolve_field(name, known)
        if resolved == CURRICULUM:
            raise DcurError("curriculum is always the table's rows; it needs no --group-by")
        if resolved not in keys:
            keys.append(resolved)
    skip = {CURRICULUM, *(resolve_field(name, known) for name in ignore)}
    varying = _violations(fields, keys, skip)
    if varying:
        raise DcurError(_difference_message(varying, fields, students, runs, keys, skip))
    _check_seeds(students, fields, keys, skip, runs)

    split_keys = [k for k in keys if k not in (ENV, ONLINE)]
    by_table: dict[tuple, list[int]] = {}
    for index, f in enumerate(fields):
        by_table.setdefault(tuple(canonical(f.get(k)) for k in split_keys), []).append(index)
    plans = []
    for table_key in sorted(by_table, key=lambda key: tuple(sort_key(v) for v in key)):
        members = by_table[table_key]
        split = {k: fields[members[0]].get(k) for k in split_keys}
        plans.append(_table_plan(runs, [students[i] for i in members], [fields[i] for i in members],
                                 split, ENV in keys, ONLINE in keys, skip))
    return plans


def _difference_message(varying: dict[str, dict[Any, int]], fields: list[dict[str, Any]],
                        students: list[RunData], runs: Runs, keys: list[str], skip: set[str]) -> str:
    order = _split_order(varying)
    parts = []
    for name in order[:4]:
        examples = sorted(varying[name].items(), key=lambda item: sort_key(item[0]))
        shown = ", ".join(f"{_show(fields[i].get(name))} in {runs.name(students[i])}"
                          for _, i in examples[:3])
        more = f", ... ({len(examples)} values)" if len(examples) > 3 else ""
        parts.append(f"{name} ({shown}{more})")
    more_fields = f" and {len(order) - 4} more fields" if len(order) > 4 else ""
    suggestion = _suggest(fields, keys, skip)
    return (f"runs that would share a table differ in {'; '.join(parts)}{more_fields}: pass "
            f"--group-by {','.join(suggestion)} to split them (or --ignore FIELD to pool over a field)")


def _check_seeds(students: list[RunData], fields: list[dict[str, Any]], keys: list[str], skip: set[str],
                 runs: Runs) -> None:
    seen: dict[tuple, RunData] = {}
    for run, f in zip(students, fields, strict=True):
        if run.seed is None:
            continue
        key = (*(canonical(f.get(k)) for k in keys), canonical(f.get(CURRICULUM)), run.seed)
        if key in seen:
            raise DcurError(f"two runs of one experiment have seed {run.seed}: {runs.name(seen[key])} and "
                            f"{runs.name(run)}; a seed counts once (remove one of them)")
        seen[key] = run


def _table_plan(runs: Runs, students: list[RunData], fields: list[dict[str, Any]], split: dict[str, Any],
                env_columns: bool, online_blocks: bool, skip: set[str]) -> TablePlan:
    columns: dict[Any, dict[Any, dict[Any, list[RunData]]]] = {}
    env_names: dict[Any, set[str]] = {}
    for run, f in zip(students, fields, strict=True):
        column = canonical(f.get(ENV)) if env_columns else None
        env_names.setdefault(column, set()).add(str(f.get(ENV) or "?"))
        block = canonical(f.get(ONLINE)) if online_blocks else None
        cells = columns.setdefault(column, {}).setdefault(block, {})
        cells.setdefault(canonical(f.get(CURRICULUM)), []).append(run)
    column_groups = []
    for column_key in sorted(columns, key=sort_key):
        blocks = columns[column_key]
        members = [run for cells in blocks.values() for cell in cells.values() for run in cell]
        teachers = {id(r.teacher): r.teacher for r in members if r.teacher is not None}
        env_name = " / ".join(sorted(env_names[column_key]))
        if len(teachers) > 1:
            raise DcurError(f"the {env_name} runs of one table learned from {len(teachers)} teachers: "
                            f"{', '.join(runs.name(t) for t in teachers.values())}; pass --group-by bag")
        if teachers and any(r.teacher is None for r in members):
            raise DcurError(f"some {env_name} runs have their teacher and some do not")
        cell_lists = {}
        for block_key in sorted(blocks, key=sort_key):
            cells = [_cell(cell_runs) for cell_runs in blocks[block_key].values()]
            cell_lists[block_key] = sorted(cells, key=lambda c: _curriculum_order(c.curriculum))
        teacher = next(iter(teachers.values()), None)
        column_groups.append(ColumnGroup(env_name, column_key, cell_lists, teacher))
    common: dict[str, Any] = {}
    varying: dict[str, dict[str, Any]] = {}
    for name in sorted({name for f in fields for name in f} - skip):
        values = {canonical(f.get(name)): f.get(name) for f in fields}
        if len(values) == 1:
            common[name] = next(iter(values.values()))
        elif name not in (ENV, BAG, ONLINE):
            varying[name] = {str(f.get(ENV) or "?"): f.get(name) for f in fields}
    block_field = ONLINE if online_blocks else None
    return TablePlan(_title(split, runs), split, column_groups, block_field, common, varying, runs)


def _cell(runs: list[RunData]) -> Cell:
    first = runs[0]
    spec = first.curriculum.spec if first.curriculum is not None else first.curriculum_spec
    return Cell(spec, first.label, first.section, sorted(runs, key=lambda r: (r.seed is None, r.seed)))


def _plain(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def format_percent(value: Any) -> str:
    number = float(value or 0.0)
    return f"{number:g}%"


def _title(split: Mapping[str, Any], runs: Runs) -> str:
    parts = []
    teacher_algo, student_algo = split.get(TEACHER_ALGO), split.get(STUDENT_ALGO)
    if TEACHER_ALGO in split or STUDENT_ALGO in split:
        left = str(teacher_algo).upper() if teacher_algo else "?"
        right = str(student_algo).upper() if student_algo else "?"
        if TEACHER_ALGO in split and STUDENT_ALGO in split:
            parts.append(f"{left} to {right} teaching")
        elif TEACHER_ALGO in split:
            parts.append(f"{left} teacher data")
        else:
            parts.append(f"{right} students")
    for name, value in split.items():
        if name in (TEACHER_ALGO, STUDENT_ALGO):
            continue
        if name == BAG and value:
            shown = display_path(Path(value).parent if Path(value).name == "bag" else Path(value), runs.root)
            parts.append(f"teacher data {shown}")
        else:
            parts.append(f"{name}={_plain(value)}")
    return "; ".join(parts)
