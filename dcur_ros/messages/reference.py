"""Hand-written CDR of TransitionBatch and Transition (numpy and struct): an independent reference.

The library encodes these with rosbags' typestore (`dcur_ros.messages`); this second
implementation of the same layouts is what tests/test_messages.py checks the library's
bytes against (and both against rclpy), and the baseline benchmarks/bench_codecs.py times
the typestore against. Nothing in the library calls it.

TransitionBatch as XCDR1 little-endian: 4-byte encapsulation header, then the fields in
.msg order; each primitive is aligned to its size relative to the payload start, and a
sequence is a uint32 length followed by its elements (aligned to the element size).
"""

from __future__ import annotations

import struct

import numpy as np

from dcur_ros.errors import ContinuityError
from dcur_ros.transitions import Transition, TransitionArrays

CDR_HEADER = b"\x00\x01\x00\x00"
_HEADER_LEN = len(CDR_HEADER)
_FIXED = np.dtype([("first_index", "<u8"), ("count", "<u4"), ("observation_dim", "<u4"),
                   ("action_dim", "<u4")])
# (field, element dtype, elements per row: "1", "obs" or "act")
_SEQUENCES = (
    ("episode", np.dtype("<u4"), "1"),
    ("step", np.dtype("<u4"), "1"),
    ("observations", np.dtype("<f8"), "obs"),
    ("actions", np.dtype("<f8"), "act"),
    ("rewards", np.dtype("<f8"), "1"),
    ("next_observations", np.dtype("<f8"), "obs"),
    ("terminated", np.dtype("u1"), "1"),
    ("truncated", np.dtype("u1"), "1"),
)


def _align(pos: int, size: int) -> int:
    return (pos + size - 1) // size * size


def batch_layout(count: int, obs_dim: int, act_dim: int) -> tuple[list[tuple[int, int]], int]:
    """[(length offset, data offset)] per sequence field (payload-relative) and the payload size."""
    per_row = {"1": 1, "obs": obs_dim, "act": act_dim}
    pos = _FIXED.itemsize
    offsets = []
    for _name, dtype, width in _SEQUENCES:
        length_at = _align(pos, 4)
        elements = count * per_row[width]
        # Fast CDR aligns a sequence's elements only when there are some.
        data_at = _align(length_at + 4, dtype.itemsize) if elements else length_at + 4
        offsets.append((length_at, data_at))
        pos = data_at + elements * dtype.itemsize
    return offsets, pos


def encode_batch(arrays: TransitionArrays, start: int, stop: int) -> bytes:
    """Rows [start, stop) of `arrays` as the CDR bytes of one TransitionBatch."""
    count = stop - start
    obs_dim, act_dim = arrays.observation_dim, arrays.action_dim
    offsets, size = batch_layout(count, obs_dim, act_dim)
    buf = np.zeros(_HEADER_LEN + size, dtype=np.uint8)
    buf[:_HEADER_LEN] = np.frombuffer(CDR_HEADER, dtype=np.uint8)
    payload = buf[_HEADER_LEN:]
    fixed = np.array([(arrays.first_index + start, count, obs_dim, act_dim)], dtype=_FIXED)
    payload[: _FIXED.itemsize] = fixed.view(np.uint8)
    rows = slice(start, stop)
    for (name, dtype, _), (length_at, data_at) in zip(_SEQUENCES, offsets, strict=True):
        column = getattr(arrays, name)[rows]
        flat = np.ascontiguousarray(column, dtype=dtype).reshape(-1)
        payload[length_at : length_at + 4] = np.array([flat.size], dtype="<u4").view(np.uint8)
        payload[data_at : data_at + flat.nbytes] = flat.view(np.uint8)
    return buf.tobytes()


def decode_batch(data: bytes | memoryview) -> TransitionArrays:
    """A TransitionBatch's CDR bytes as arrays (views into `data`); ContinuityError if malformed."""
    if len(data) < _HEADER_LEN + _FIXED.itemsize or bytes(data[:2]) != CDR_HEADER[:2]:
        raise ContinuityError("TransitionBatch message is not little-endian CDR")
    fixed = np.frombuffer(data, dtype=_FIXED, count=1, offset=_HEADER_LEN)[0]
    count, obs_dim, act_dim = int(fixed["count"]), int(fixed["observation_dim"]), int(fixed["action_dim"])
    offsets, size = batch_layout(count, obs_dim, act_dim)
    if len(data) < _HEADER_LEN + size:
        raise ContinuityError(
            f"TransitionBatch at index {int(fixed['first_index'])} is truncated: "
            f"{len(data)} bytes for {count} rows"
        )
    per_row = {"1": 1, "obs": obs_dim, "act": act_dim}
    columns: dict[str, np.ndarray] = {}
    for (name, dtype, width), (length_at, data_at) in zip(_SEQUENCES, offsets, strict=True):
        length = int(np.frombuffer(data, dtype="<u4", count=1, offset=_HEADER_LEN + length_at)[0])
        if length != count * per_row[width]:
            raise ContinuityError(
                f"TransitionBatch at index {int(fixed['first_index'])}: {name} has {length} values, "
                f"expected {count * per_row[width]}"
            )
        column = np.frombuffer(data, dtype=dtype, count=length, offset=_HEADER_LEN + data_at)
        columns[name] = column.reshape(count, per_row[width]) if width != "1" else column
    return TransitionArrays(
        first_index=int(fixed["first_index"]),
        episode=columns["episode"],
        step=columns["step"],
        observations=columns["observations"],
        actions=columns["actions"],
        rewards=columns["rewards"],
        next_observations=columns["next_observations"],
        terminated=columns["terminated"].view(bool),
        truncated=columns["truncated"].view(bool),
    )


def encode_transition(t: Transition) -> bytes:
    """One Transition as CDR bytes, with `struct` (layout: dcur_ros.messages.cdr's docstring)."""
    obs = np.ascontiguousarray(t.observation, dtype="<f8").ravel()
    act = np.ascontiguousarray(t.action, dtype="<f8").ravel()
    nxt = np.ascontiguousarray(t.next_observation, dtype="<f8").ravel()
    o, a = obs.shape[0], act.shape[0]
    if nxt.shape[0] != o:
        raise ValueError(f"next_observation has {nxt.shape[0]} values, observation has {o}")
    return b"".join(
        (
            CDR_HEADER,
            struct.pack("<QIII4x", t.index, t.episode, t.step, o),
            obs.tobytes(),
            struct.pack("<I4x", a),
            act.tobytes(),
            struct.pack("<dI4x", t.reward, o),
            nxt.tobytes(),
            struct.pack("<??", bool(t.terminated), bool(t.truncated)),
        )
    )
