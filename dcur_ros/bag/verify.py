"""`verify_bag`: read a bag end to end and list everything wrong with it."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from dcur_ros.bag.reader import (
    RawTopic,
    _open_reader,
    _scan_bag,
    arrays_from_raw,
    check_bag_dir,
    read_custom_data,
)
from dcur_ros.bag.schema import (
    EPISODES_TOPIC,
    EVALUATIONS_TOPIC,
    PROVENANCE_KEYS,
    TOPIC_TYPES,
    TRANSITIONS_TOPIC,
    decode_provenance,
)
from dcur_ros.errors import BagError, DcurError
from dcur_ros.messages import decode_episode, decode_evaluation
from dcur_ros.transitions import EpisodeResult, TransitionArrays

T = TypeVar("T")
MAX_PROBLEMS = 20
#: Provenance keys without which a bag cannot be used as teacher data.
REQUIRED_KEYS = ("dcur.env_id", "dcur.observation_dim", "dcur.action_dim", "dcur.version")


@dataclass
class VerifyReport:
    """The outcome of `verify_bag`: ok when `problems` is empty."""

    path: Path
    problems: list[str] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    first_index: int | None = None
    last_index: int | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.problems

    def add(self, problem: str) -> None:
        """Record a problem (at most MAX_PROBLEMS are kept, then a count)."""
        if len(self.problems) < MAX_PROBLEMS:
            self.problems.append(problem)
        elif len(self.problems) == MAX_PROBLEMS:
            self.problems.append("... more problems not listed")


def verify_bag(path: Path | str) -> VerifyReport:
    """Check a bag: readable end to end, continuity, dims vs provenance, episodes vs transitions.

    Raises BagError only when `path` is not a bag at all (missing, not a directory,
    empty); every other defect is listed in the report.
    """
    path = Path(path)
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if not path.is_dir():
        raise BagError(f"bag {path} is not a directory")
    report = VerifyReport(path=path)
    try:
        check_bag_dir(path)
        provenance = decode_provenance(read_custom_data(path))
        reader, files = _open_reader(path)
        try:
            expected_counts = {name: int(t.msgcount) for name, t in reader.topics.items()}
        finally:
            reader.close()
        raw = _scan_bag(files)
    except DcurError as exc:
        report.add(str(exc))
        return report

    report.counts = {topic: len(r.data) for topic, r in raw.items()}
    for topic, count in expected_counts.items():
        if report.counts.get(topic, 0) != count:
            report.add(
                f"{topic}: metadata.yaml says {count} messages, the MCAP holds {report.counts.get(topic, 0)}"
            )
    for topic, r in raw.items():
        want = TOPIC_TYPES.get(topic)
        if want is None:
            report.warnings.append(f"unexpected topic {topic} ({r.msgtype})")
        elif r.msgtype != want:
            report.add(f"{topic} has type {r.msgtype}, expected {want}")

    _check_provenance(report, provenance)
    arrays = _check_transitions(report, raw.get(TRANSITIONS_TOPIC), provenance)
    episodes = _decode_all(report, raw.get(EPISODES_TOPIC), decode_episode)
    _decode_all(report, raw.get(EVALUATIONS_TOPIC), decode_evaluation)
    if arrays is not None:
        _check_episodes(report, episodes, arrays)
        _check_action_bounds(report, arrays, provenance)
        # A filtered rollout stores only some of each episode's steps, renumbered (`dcur rollout`).
        if provenance.get("dcur.rollout_filter") not in (True, "true"):
            _check_chain(report, arrays)
            _check_time_limits(report, arrays, provenance)
    return report


def _check_provenance(report: VerifyReport, provenance: dict[str, object]) -> None:
    for key in REQUIRED_KEYS:
        if key not in provenance:
            report.add(f"provenance lacks {key}")
    for key in PROVENANCE_KEYS:
        if key not in provenance and key not in REQUIRED_KEYS:
            report.warnings.append(f"provenance lacks {key}")
    act_dim = provenance.get("dcur.action_dim")
    for key in ("dcur.action_low", "dcur.action_high"):
        bound = provenance.get(key)
        if isinstance(bound, tuple) and isinstance(act_dim, int) and len(bound) != act_dim:
            report.add(f"provenance {key} has {len(bound)} values, action_dim is {act_dim}")


def _check_transitions(
    report: VerifyReport, raw: RawTopic | None, provenance: dict[str, object]
) -> TransitionArrays | None:
    if raw is None or not raw.data:
        report.add(f"bag has no transitions ({TRANSITIONS_TOPIC} missing or empty)")
        return None
    try:
        arrays = arrays_from_raw(raw, TRANSITIONS_TOPIC)
    except DcurError as exc:
        report.add(str(exc))
        return None
    report.first_index = arrays.first_index
    report.last_index = arrays.first_index + len(arrays) - 1
    for key, got in (
        ("dcur.observation_dim", arrays.observation_dim),
        ("dcur.action_dim", arrays.action_dim),
    ):
        want = provenance.get(key)
        if want is not None and want != got:
            report.add(f"transitions have {key.split('.')[1]} {got}, provenance says {want}")
    for name in ("observations", "actions", "rewards", "next_observations"):
        values = getattr(arrays, name)
        finite = np.isfinite(values)
        if not finite.all():
            row = int(np.argmax(~finite.reshape(len(arrays), -1).all(axis=1)))
            report.add(f"{name} has non-finite values (first at index {row})")
    both = arrays.terminated & arrays.truncated
    if both.any():
        report.warnings.append(f"{int(both.sum())} transitions are both terminated and truncated")
    return arrays


def _decode_all(
    report: VerifyReport, raw: RawTopic | None, decode: Callable[[bytes | memoryview], T]
) -> list[T]:
    out: list[T] = []
    if raw is None:
        return out
    order = np.argsort(np.asarray(raw.log_times, dtype=np.uint64), kind="stable")
    for i in order:
        try:
            out.append(decode(raw.data[i]))
        except DcurError as exc:
            report.add(f"{raw.msgtype} message {int(i)}: {exc}")
    return out


def _check_episodes(report: VerifyReport, episodes: list[EpisodeResult], arrays: TransitionArrays) -> None:
    n = len(arrays)
    expected_first = 0
    for k, ep in enumerate(episodes):
        name = f"episode {ep.episode}"
        if ep.episode != k:
            report.add(f"{name} is the {k}-th episode message (episode numbers must count from 0)")
        if ep.first_index != expected_first:
            report.add(f"{name} starts at index {ep.first_index}, expected {expected_first}")
        if ep.end_index - ep.first_index != ep.length:
            report.add(
                f"{name}: length {ep.length} != end_index - first_index = {ep.end_index - ep.first_index}"
            )
        expected_first = ep.end_index
        if not 0 <= ep.first_index < ep.end_index <= n:
            report.add(f"{name} spans [{ep.first_index}, {ep.end_index}) outside the transitions [0, {n})")
            continue
        span = slice(ep.first_index, ep.end_index)
        if np.any(arrays.episode[span] != ep.episode):
            report.add(f"{name}: its transitions carry other episode numbers")
        if np.any(arrays.step[span] != np.arange(ep.length, dtype=np.uint32)):
            report.add(f"{name}: its transitions' steps are not 0..{ep.length - 1}")
        last = ep.end_index - 1
        if bool(arrays.terminated[last]) != ep.terminated or bool(arrays.truncated[last]) != ep.truncated:
            report.add(f"{name}: terminated/truncated differ from its last transition {last}")
        if np.any(arrays.terminated[ep.first_index : last]):
            report.add(f"{name}: a transition before its last is terminated")
        total = float(np.sum(arrays.rewards[span]))
        if not math.isclose(total, ep.episode_return, rel_tol=1e-6, abs_tol=1e-6):
            report.add(f"{name}: episode_return {ep.episode_return} != sum of rewards {total}")


def _flag(report: VerifyReport, rows: np.ndarray, what: str) -> None:
    """Add "<count> <what> (first at: i, j, k and n more)" when any of the boolean `rows` is set."""
    found = np.flatnonzero(rows)
    if len(found):
        shown = ", ".join(str(int(i)) for i in found[:3])
        more = f" and {len(found) - 3} more" if len(found) > 3 else ""
        report.add(f"{len(found)} {what} (first at: {shown}{more})")


def _check_chain(report: VerifyReport, arrays: TransitionArrays) -> None:
    """Each step starts where the step before it in its episode ended: obs2[i] == obs[i+1].

    Only where row i+1 is the next step of row i's episode: a reordered bag keeps every tuple's
    own episode and step.
    """
    next_step = (arrays.episode[1:] == arrays.episode[:-1]) & (arrays.step[1:] == arrays.step[:-1] + 1)
    broken = next_step & np.any(arrays.next_observations[:-1] != arrays.observations[1:], axis=1)
    _flag(report, broken, "indices i inside an episode with next_observation[i] != observation[i+1]")


def _check_action_bounds(
    report: VerifyReport, arrays: TransitionArrays, provenance: dict[str, object]
) -> None:
    low, high = provenance.get("dcur.action_low"), provenance.get("dcur.action_high")
    if not isinstance(low, tuple) or not isinstance(high, tuple) or len(low) != arrays.action_dim:
        return
    outside = np.any((arrays.actions < np.asarray(low)) | (arrays.actions > np.asarray(high)), axis=1)
    _flag(report, outside, "actions outside the action bounds")


def _check_time_limits(
    report: VerifyReport, arrays: TransitionArrays, provenance: dict[str, object]
) -> None:
    """A time limit truncates an episode and is never a termination (the critic bootstraps through it)."""
    max_steps = provenance.get("dcur.max_episode_steps")
    if not isinstance(max_steps, int) or max_steps <= 0:
        return
    at_limit = arrays.step == max_steps - 1
    _flag(report, arrays.truncated & ~at_limit,
          f"transitions truncated before the time limit of {max_steps} steps")
    _flag(report, at_limit & ~arrays.truncated & ~arrays.terminated,
          f"transitions reach the time limit of {max_steps} steps without ending their episode")
