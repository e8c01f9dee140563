"""The paper's Table I, with its standard errors, and a report's tables set beside it.

The values are the appendix version of Table I ("Offline RL Results with DCUR ... with
standard error included"): TD3 students, offline, each curriculum over 5 student seeds
from one TD3 teacher per environment, 250 epochs. Each is (mean, standard error) of M1
and of M2 as the paper prints them.

`compare(table)` finds, in one report table of TD3 students from a TD3 teacher without
online data, the rows and environments the paper also has (matched by environment name
without its version: our Hopper-v5 is the paper's Hopper-v3) and returns our values
beside the paper's, and for every pair of those curricula the order each side shows by
the paper's own rule: a is above b when mean_a - se_a > mean_b + se_b, and the two tie
when their standard errors overlap.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import CurriculumError
from dcur_ros.results.identity import ONLINE, STUDENT_ALGO, TEACHER_ALGO
from dcur_ros.results.tables import Stat, Table

ENVIRONMENTS = ("Ant-v3", "HalfCheetah-v3", "Hopper-v3", "Walker2d-v3")

# Per curriculum: for each environment in ENVIRONMENTS, (M1, SE, M2, SE).
TABLE_I: dict[str, tuple[tuple[float, float, float, float], ...]] = {
    "add:f=50K": ((219.9, 765.0, 382.0, 504.3), (8067.3, 123.6, 7147.0, 45.7),
                  (2986.2, 191.3, 1669.5, 141.3), (2715.6, 404.1, 1712.1, 148.6)),
    "add:f=100K": ((-604.2, 724.9, -409.6, 420.5), (7416.2, 540.2, 7052.6, 83.6),
                   (2627.4, 272.3, 1980.1, 64.1), (2746.7, 231.3, 1810.5, 191.5)),
    "add:f=200K": ((288.4, 454.4, -620.4, 385.4), (8028.4, 321.1, 6521.5, 138.7),
                   (2525.3, 173.0, 1887.9, 99.1), (2691.8, 266.4, 1651.9, 38.3)),
    "add:f=500K": ((283.3, 667.1, -801.1, 254.5), (7108.7, 449.6, 5041.2, 307.2),
                   (2498.0, 105.5, 1546.2, 98.1), (1515.7, 214.4, 1183.5, 81.8)),
    "add:f=1M": ((-1552.1, 354.0, -1390.5, 90.0), (7447.3, 187.8, 3846.8, 237.9),
                 (2323.0, 323.0, 1610.3, 77.3), (1741.4, 226.8, 1096.4, 76.9)),
    "add:p=800K,f=0": ((-889.7, 516.1, 1497.9, 420.5), (7650.4, 806.4, 6942.7, 142.0),
                       (2132.2, 255.2, 1924.4, 132.5), (792.0, 343.2, 1521.8, 74.7)),
    "scale:c=0.5": ((285.0, 843.9, 301.4, 318.9), (7467.8, 52.3, 6261.9, 83.9),
                    (2332.3, 467.5, 1450.5, 86.2), (1866.0, 589.1, 799.9, 111.5)),
    "scale:c=0.75": ((167.0, 791.9, 412.2, 179.0), (7392.6, 235.4, 6689.2, 67.5),
                     (3284.7, 103.0, 1818.2, 101.9), (1864.9, 410.8, 1251.5, 71.4)),
    "scale:c=1.0": ((825.6, 1022.4, 1103.7, 628.9), (8305.3, 246.2, 6980.0, 111.6),
                    (2984.3, 170.3, 2092.6, 84.8), (2178.5, 317.5, 1305.7, 86.6)),
    "scale:c=1.1": ((2952.5, 217.5, 2212.0, 194.4), (8306.0, 255.1, 7095.6, 79.4),
                    (3185.2, 174.4, 2317.1, 60.1), (2423.9, 278.7, 1698.1, 59.6)),
    "scale:c=1.25": ((-1851.1, 197.1, 199.6, 515.2), (7843.8, 150.2, 7175.4, 39.4),
                     (2755.5, 113.8, 1891.9, 107.0), (2839.4, 126.6, 1747.4, 85.8)),
}

TEACHER: tuple[tuple[float, float], ...] = ((4876.2, 3975.8), (8573.6, 7285.5), (3635.2, 2791.9),
                                            (3927.9, 2579.8))
"""The TD3 teacher's (M1, M2) per environment (one run, so no standard error)."""

# With at most 1M teacher transitions, f=1M allows all of them from the start: `all`.
SAME_AS = {"all": "add:f=1M"}


@dataclass(frozen=True)
class Entry:
    """One row of one environment: ours beside the paper's (M1 and M2 each)."""

    label: str
    environment: str
    paper_environment: str
    ours: tuple[Stat, Stat]
    paper: tuple[Stat, Stat]


@dataclass(frozen=True)
class Order:
    """How two curricula order in one metric, here and in the paper."""

    first: str
    second: str
    environment: str
    metric: str
    ours: str
    paper: str

    @property
    def agrees(self) -> bool:
        return self.ours == self.paper


@dataclass(frozen=True)
class Comparison:
    entries: list[Entry]
    teachers: list[Entry]
    orders: list[Order]


def paper_key(spec: str | None) -> str | None:
    """The TABLE_I key of a curriculum spec (any spelling of it), or None if the paper has no such row."""
    try:
        curriculum = Curriculum.parse(spec) if spec else None
    except CurriculumError:
        return None
    if curriculum is None:
        return None
    spec = SAME_AS.get(curriculum.spec, curriculum.spec)
    for key in TABLE_I:
        if Curriculum.parse(key) == Curriculum.parse(spec):
            return key
    return None


def paper_environment(name: str) -> int | None:
    """The index in ENVIRONMENTS of an environment by its name without the version, or None."""
    family = name.split("-v")[0].lower()
    for index, environment in enumerate(ENVIRONMENTS):
        if environment.split("-v")[0].lower() == family:
            return index
    return None


def order(a: Stat, b: Stat) -> str:
    """"above", "below" or "tie" (standard errors overlapping), by the paper's rule; nan SE counts 0."""
    a_se, b_se = (0.0 if math.isnan(s.se) else s.se for s in (a, b))
    if a.mean - a_se > b.mean + b_se:
        return "above"
    if b.mean - b_se > a.mean + a_se:
        return "below"
    return "tie"


def comparable(table: Table) -> bool:
    """Whether `table` is the paper's Table I setting: TD3 students of a TD3 teacher, offline."""
    common = table.plan.common if table.plan is not None else {}
    online = common.get(ONLINE, 0)
    return (str(common.get(STUDENT_ALGO, "")).lower() == "td3"
            and str(common.get(TEACHER_ALGO, "")).lower() == "td3" and not online)


def compare(table: Table) -> Comparison | None:
    """Our rows and environments that Table I also has, beside it; None if there are none."""
    if not comparable(table):
        return None
    columns = [(c, name, paper_environment(name)) for c, name in enumerate(table.columns)]
    columns = [(c, name, index) for c, name, index in columns if index is not None]
    entries, teachers, orders = [], [], []
    for c, name, index in columns:
        matched = []
        for row in table.rows:
            key = paper_key(row.curriculum)
            if key is None or row.cells[c] is None:
                continue
            m1, m1_se, m2, m2_se = TABLE_I[key][index]
            paper_label = Curriculum.parse(key).label
            label = row.label if row.label.startswith(paper_label) else f"{row.label} (paper: {paper_label})"
            entry = Entry(label, name, ENVIRONMENTS[index], row.cells[c],
                          (Stat(m1, m1_se, 5), Stat(m2, m2_se, 5)))
            entries.append(entry)
            matched.append(entry)
        for a, b in itertools.combinations(matched, 2):
            for metric in (0, 1):
                orders.append(Order(a.label, b.label, name, ("M1", "M2")[metric],
                                    order(a.ours[metric], b.ours[metric]),
                                    order(a.paper[metric], b.paper[metric])))
        if table.teacher_row is not None and table.teacher_row.cells[c] is not None:
            m1, m2 = TEACHER[index]
            row = table.teacher_row
            teachers.append(Entry(row.label, name, ENVIRONMENTS[index], row.cells[c],
                                  (Stat(m1, math.nan, 1), Stat(m2, math.nan, 1))))
    if not entries:
        return None
    return Comparison(entries, teachers, orders)


def _stat(stat: Stat, decimals: int) -> str:
    if math.isnan(stat.se):
        return f"{stat.mean:.{decimals}f}"
    return f"{stat.mean:.{decimals}f} ± {stat.se:.{decimals}f}"


def to_markdown(comparison: Comparison, decimals: int = 1) -> str:
    """Our values beside the paper's, then the orders of every pair of curricula and whether they agree."""
    lines = ["| curriculum | environment (paper's) | M1 ours | M1 paper | M2 ours | M2 paper |",
             "|---|---|---:|---:|---:|---:|"]
    for entry in [*comparison.entries, *comparison.teachers]:
        lines.append(f"| {entry.label} | {entry.environment} ({entry.paper_environment}) "
                     f"| {_stat(entry.ours[0], decimals)} | {_stat(entry.paper[0], decimals)} "
                     f"| {_stat(entry.ours[1], decimals)} | {_stat(entry.paper[1], decimals)} |")
    text = "\n".join(lines) + "\n"
    if comparison.orders:
        text += ("\nEach pair of curricula, by the paper's rule (a is above b when mean_a - SE_a > "
                 "mean_b + SE_b; otherwise their SEs overlap and they tie):\n\n"
                 "| a | b | environment | metric | ours: a is | paper: a is | agrees |\n"
                 "|---|---|---|---|---|---|---|\n")
        text += "\n".join(f"| {o.first} | {o.second} | {o.environment} | {o.metric} | {o.ours} | {o.paper} "
                          f"| {'yes' if o.agrees else 'no'} |" for o in comparison.orders) + "\n"
    return text
