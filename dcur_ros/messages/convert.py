"""Conversions between the dataclasses of `dcur_ros.transitions` and message objects.

Two kinds of message object carry the same fields: the classes rclpy generates from
`dcur_interfaces` (used by the nodes) and the dataclasses rosbags builds from the same
`.msg` files (used by bags and the CDR codecs). These functions only set and read
attributes, so they serve both without importing rclpy, and the field semantics are
defined once: integers and flags as Python `int`/`bool`, observations and actions as
flat float64 numpy arrays, and an evaluation's summary statistics NaN when it has no
episodes. `fill_*` sets the fields of an existing message (a new one, or a service
response's own `transition` field) and returns it; `*_from_message` copies the
values out, so the dataclass never aliases the message's buffers.
"""

from __future__ import annotations

import array
from typing import Any, TypeVar

import numpy as np

from dcur_ros.errors import ContinuityError
from dcur_ros.transitions import EnvSpec, EpisodeResult, EvaluationResult, Transition, TransitionArrays

M = TypeVar("M")

_TYPECODES = {np.dtype(np.float64): "d", np.dtype(np.uint32): "I"}

BATCH_COLUMNS = (  # TransitionBatch's array fields: name, dtype, row width (None: one value per row)
    ("episode", np.uint32, None),
    ("step", np.uint32, None),
    ("observations", np.float64, "obs"),
    ("actions", np.float64, "act"),
    ("rewards", np.float64, None),
    ("next_observations", np.float64, "obs"),
    ("terminated", np.bool_, None),
    ("truncated", np.bool_, None),
)


def _flat(values: Any, dtype: type) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=dtype).reshape(-1)


def transition_fields(t: Transition) -> dict[str, Any]:
    """The field values of a `Transition` message for `t`."""
    return {
        "index": int(t.index),
        "episode": int(t.episode),
        "step": int(t.step),
        "observation": _flat(t.observation, np.float64),
        "action": _flat(t.action, np.float64),
        "reward": float(t.reward),
        "next_observation": _flat(t.next_observation, np.float64),
        "terminated": bool(t.terminated),
        "truncated": bool(t.truncated),
    }


def episode_fields(e: EpisodeResult) -> dict[str, Any]:
    """The field values of an `EpisodeResult` message for `e`."""
    return {
        "episode": int(e.episode),
        "episode_return": float(e.episode_return),
        "length": int(e.length),
        "first_index": int(e.first_index),
        "end_index": int(e.end_index),
        "terminated": bool(e.terminated),
        "truncated": bool(e.truncated),
        "wall_time": float(e.wall_time),
    }


def evaluation_fields(ev: EvaluationResult) -> dict[str, Any]:
    """The field values of an `EvaluationResult` message for `ev` (NaN statistics when empty)."""
    returns = _flat(ev.episode_returns, np.float64)
    lengths = _flat(ev.episode_lengths, np.uint32)
    has_returns, has_lengths = returns.size > 0, lengths.size > 0
    nan = float("nan")
    return {
        "epoch": int(ev.epoch),
        "env_steps": int(ev.env_steps),
        "gradient_steps": int(ev.gradient_steps),
        "episode_returns": returns,
        "episode_lengths": lengths,
        "mean_return": ev.mean_return if has_returns else nan,
        "std_return": ev.std_return if has_returns else nan,
        "min_return": ev.min_return if has_returns else nan,
        "max_return": ev.max_return if has_returns else nan,
        "mean_length": ev.mean_length if has_lengths else nan,
        "wall_time": float(ev.wall_time),
    }


def batch_fields(arrays: TransitionArrays) -> dict[str, Any]:
    """The field values of a `TransitionBatch` message holding `arrays` (flat, row-major columns)."""
    fields: dict[str, Any] = {"first_index": int(arrays.first_index), "count": len(arrays),
                              "observation_dim": arrays.observation_dim, "action_dim": arrays.action_dim}
    for name, dtype, _ in BATCH_COLUMNS:
        column = _flat(getattr(arrays, name), dtype)
        fields[name] = column.tolist() if dtype is np.bool_ else column  # bool[] is a list in rclpy
    return fields


def _fill(msg: M, fields: dict[str, Any]) -> M:
    for name, value in fields.items():
        if isinstance(value, np.ndarray):
            try:
                setattr(msg, name, value)
            except (AssertionError, TypeError):
                # rclpy with ROS_PYTHON_CHECK_FIELDS=1 accepts only sequences or array.array.
                setattr(msg, name, array.array(_TYPECODES[value.dtype], value.tobytes()))
        else:
            setattr(msg, name, value)
    return msg


def fill_transition(msg: M, t: Transition) -> M:
    """Set every field of the `Transition` message `msg` from `t`; returns `msg`."""
    return _fill(msg, transition_fields(t))


def fill_episode(msg: M, e: EpisodeResult) -> M:
    """Set every field of the `EpisodeResult` message `msg` from `e`; returns `msg`."""
    return _fill(msg, episode_fields(e))


def fill_evaluation(msg: M, ev: EvaluationResult) -> M:
    """Set every field of the `EvaluationResult` message `msg` from `ev`; returns `msg`."""
    return _fill(msg, evaluation_fields(ev))


def fill_batch(msg: M, arrays: TransitionArrays) -> M:
    """Set every field of the `TransitionBatch` message `msg` from `arrays`; returns `msg`."""
    return _fill(msg, batch_fields(arrays))


def batch_from_message(msg: Any, copy: bool = True) -> TransitionArrays:
    """The `TransitionArrays` of a `TransitionBatch` message (copies, or views with `copy` false).

    ContinuityError, with a one-line message, when its arrays do not have `count` rows
    of the dimensions it announces.
    """
    count = int(msg.count)
    widths = {None: 1, "obs": int(msg.observation_dim), "act": int(msg.action_dim)}
    columns = {}
    for name, dtype, width in BATCH_COLUMNS:
        values = np.array(getattr(msg, name), dtype=dtype) if copy else np.asarray(getattr(msg, name))
        if values.size != count * widths[width]:
            raise ContinuityError(f"TransitionBatch at index {msg.first_index}: {name} has {values.size} "
                                  f"values, expected {count * widths[width]}")
        columns[name] = values.reshape(count, widths[width]) if width else values
    return TransitionArrays(first_index=int(msg.first_index), **columns)


def transition_from_message(msg: Any) -> Transition:
    """A `Transition` from a `Transition` message (arrays copied, float64)."""
    return Transition(
        index=int(msg.index),
        episode=int(msg.episode),
        step=int(msg.step),
        observation=np.array(msg.observation, dtype=np.float64),
        action=np.array(msg.action, dtype=np.float64),
        reward=float(msg.reward),
        next_observation=np.array(msg.next_observation, dtype=np.float64),
        terminated=bool(msg.terminated),
        truncated=bool(msg.truncated),
    )


def episode_from_message(msg: Any) -> EpisodeResult:
    """An `EpisodeResult` from an `EpisodeResult` message."""
    return EpisodeResult(
        episode=int(msg.episode),
        episode_return=float(msg.episode_return),
        length=int(msg.length),
        first_index=int(msg.first_index),
        end_index=int(msg.end_index),
        terminated=bool(msg.terminated),
        truncated=bool(msg.truncated),
        wall_time=float(msg.wall_time),
    )


def evaluation_from_message(msg: Any) -> EvaluationResult:
    """An `EvaluationResult` from a message (its statistics are recomputed by the dataclass)."""
    return EvaluationResult(
        epoch=int(msg.epoch),
        env_steps=int(msg.env_steps),
        gradient_steps=int(msg.gradient_steps),
        episode_returns=tuple(float(x) for x in msg.episode_returns),
        episode_lengths=tuple(int(x) for x in msg.episode_lengths),
        wall_time=float(msg.wall_time),
    )


def fill_env_spec(msg: M, spec: EnvSpec) -> M:
    """Set the environment fields of a `DescribeEnv` response `msg` from `spec`; returns `msg`."""
    return _fill(msg, {"env_id": spec.env_id, "observation_dim": spec.observation_dim,
                       "action_dim": spec.action_dim, "action_low": list(spec.action_low),
                       "action_high": list(spec.action_high), "max_episode_steps": spec.max_episode_steps})


def env_spec_from_message(msg: Any) -> EnvSpec:
    """The environment a `DescribeEnv` response describes."""
    return EnvSpec(env_id=str(msg.env_id), observation_dim=int(msg.observation_dim),
                   action_dim=int(msg.action_dim), action_low=tuple(float(x) for x in msg.action_low),
                   action_high=tuple(float(x) for x in msg.action_high),
                   max_episode_steps=int(msg.max_episode_steps))
