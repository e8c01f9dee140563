"""CDR codecs (bytes in, bytes out) for the dcur messages, shared by nodes and bags.

Every codec goes through rosbags' typestore (`get_typestore()`), which derives the wire
format from the same `.msg` files as the ROS interface package, so the bytes equal
rclpy's serialization (the tests check this) and nobody maintains wire code by hand.
Given a memoryview, its decoders return numpy views into the buffer.

One path is hand-written: decoding a whole bag's worth of `Transition` messages
(`decode_transitions`), where one numpy structured view over the concatenated messages
replaces one Python object per message (benchmarks/bench_codecs.py and
docs/benchmarks.md compare the two). `transition_dtype` describes that layout and
`peek_transition` reads a message's index and dimensions from its first bytes.

CDR layout of `dcur_interfaces/msg/Transition` (offsets relative to the payload, which
starts after the 4-byte encapsulation header `00 01 00 00`; o = observation_dim,
a = action_dim)::

    0        uint64  index
    8        uint32  episode
    12       uint32  step
    16       uint32  len(observation) = o;  24 .. 24+8o  float64[o]
    24+8o    uint32  len(action) = a;       32+8o ..     float64[a]
    32+8o+8a float64 reward
    40+8o+8a uint32  len(next_observation) = o;  48+8o+8a .. float64[o]
    48+16o+8a bool terminated, bool truncated      (payload size 50+16o+8a)
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Sequence
from typing import Any

import numpy as np

from dcur_ros.errors import BagError, ContinuityError, one_line
from dcur_ros.messages.convert import (
    BATCH_COLUMNS,
    batch_from_message,
    episode_fields,
    episode_from_message,
    evaluation_fields,
    evaluation_from_message,
    transition_fields,
    transition_from_message,
)
from dcur_ros.messages.definitions import (
    EPISODE_TYPE,
    EVALUATION_TYPE,
    TRANSITION_BATCH_TYPE,
    TRANSITION_TYPE,
    get_typestore,
)
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition, TransitionArrays

#: Little-endian plain CDR encapsulation header.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
_HEADER_LEN = len(CDR_LE_HEADER)


def is_little_endian_cdr(data: bytes | memoryview) -> bool:
    """Whether `data` starts with the little-endian plain CDR encapsulation header."""
    return len(data) >= _HEADER_LEN and bytes(data[:2]) == CDR_LE_HEADER[:2]


def sequence_number(msgtype: str, data: bytes | memoryview) -> int:
    """The first field of a raw Transition (its uint64 index), Episode or Evaluation (a uint32:
    episode number, epoch) CDR message. Raises BagError when the bytes are not little-endian CDR."""
    if len(data) < _HEADER_LEN + 8 or not is_little_endian_cdr(data):
        raise BagError(f"raw {msgtype} message is not little-endian CDR")
    return struct.unpack_from("<Q" if msgtype == TRANSITION_TYPE else "<I", data, _HEADER_LEN)[0]


# --------------------------------------------------------------------------- generic


def new_message(msgtype: str, **fields: Any) -> Any:
    """A rosbags message object of `msgtype` with these fields (all of them must be given)."""
    return get_typestore().types[msgtype](**fields)


def serialize(msg: Any, msgtype: str) -> bytes:
    """Little-endian CDR bytes of a rosbags message object."""
    return bytes(get_typestore().serialize_cdr(msg, msgtype, little_endian=True))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """A rosbags message object from CDR bytes; BagError if they do not decode.

    Its arrays are views into `data` (a memoryview keeps rosbags from copying the payload).
    """
    try:
        return get_typestore().deserialize_cdr(memoryview(data), msgtype)
    except Exception as exc:  # rosbags' generated decoders raise several types for malformed CDR
        raise BagError(f"cannot decode {msgtype} message ({len(data)} bytes): {one_line(exc)}") from None


# --------------------------------------------------------------------------- Transition


def encode_transition(t: Transition) -> bytes:
    """CDR bytes of a Transition (the bytes rclpy publishes for it)."""
    return serialize(new_message(TRANSITION_TYPE, **transition_fields(t)), TRANSITION_TYPE)


def decode_transition(data: bytes | memoryview) -> Transition:
    """A Transition from its CDR bytes; BagError if they are not a Transition."""
    return transition_from_message(deserialize(data, TRANSITION_TYPE))


def transition_payload_size(observation_dim: int, action_dim: int) -> int:
    """Bytes of a Transition CDR message including the 4-byte header (no trailing padding)."""
    return _HEADER_LEN + 50 + 16 * observation_dim + 8 * action_dim


@functools.cache
def transition_dtype(observation_dim: int, action_dim: int) -> np.dtype:
    """A numpy structured dtype that overlays one Transition CDR message (header included)."""
    o, a = observation_dim, action_dim
    h = _HEADER_LEN
    fields: dict[str, tuple[Any, int]] = {
        "header": (np.dtype("<u2"), 0),
        "index": (np.dtype("<u8"), h + 0),
        "episode": (np.dtype("<u4"), h + 8),
        "step": (np.dtype("<u4"), h + 12),
        "obs_len": (np.dtype("<u4"), h + 16),
        "observation": (np.dtype(("<f8", (o,))), h + 24),
        "act_len": (np.dtype("<u4"), h + 24 + 8 * o),
        "action": (np.dtype(("<f8", (a,))), h + 32 + 8 * o),
        "reward": (np.dtype("<f8"), h + 32 + 8 * o + 8 * a),
        "next_len": (np.dtype("<u4"), h + 40 + 8 * o + 8 * a),
        "next_observation": (np.dtype(("<f8", (o,))), h + 48 + 8 * o + 8 * a),
        "terminated": (np.dtype("u1"), h + 48 + 16 * o + 8 * a),
        "truncated": (np.dtype("u1"), h + 49 + 16 * o + 8 * a),
    }
    return np.dtype(
        {
            "names": list(fields),
            "formats": [f[0] for f in fields.values()],
            "offsets": [f[1] for f in fields.values()],
            "itemsize": transition_payload_size(o, a),
        }
    )


def peek_transition(data: bytes | memoryview) -> tuple[int, int, int]:
    """Return `(index, observation_dim, action_dim)` of a Transition CDR message.

    Raises BagError when the bytes are not a little-endian CDR Transition.
    """
    size = len(data)
    if size < _HEADER_LEN + 24 or bytes(data[0:2]) != CDR_LE_HEADER[0:2]:
        raise BagError(f"not a little-endian CDR Transition ({size} bytes, header {bytes(data[:4]).hex()})")
    index, _, _, obs_dim = struct.unpack_from("<QIII", data, _HEADER_LEN)
    act_off = _HEADER_LEN + 24 + 8 * obs_dim
    if size < act_off + 4:
        raise BagError(f"Transition CDR of {size} bytes is too short for observation_dim {obs_dim}")
    (act_dim,) = struct.unpack_from("<I", data, act_off)
    expected = transition_payload_size(obs_dim, act_dim)
    if size < expected or size > expected + 8:
        raise BagError(
            f"Transition CDR has {size} bytes, expected {expected} for "
            f"observation_dim {obs_dim} and action_dim {act_dim}"
        )
    (next_dim,) = struct.unpack_from("<I", data, _HEADER_LEN + 40 + 8 * obs_dim + 8 * act_dim)
    if next_dim != obs_dim:
        raise BagError(
            f"Transition CDR has next_observation length {next_dim} != observation length {obs_dim}"
        )
    return index, obs_dim, act_dim


def decode_transitions_with_index(
    messages: Sequence[bytes | memoryview],
) -> tuple[np.ndarray, TransitionArrays]:
    """Bulk-decode Transition CDR messages, in the given order.

    Returns the `index` field of every message (uint64) and the arrays; the arrays'
    `first_index` is the first message's index (continuity is the caller's check).
    Every message must have the dimensions of the first; raises BagError otherwise.
    """
    if not messages:
        raise BagError("no Transition messages to decode")
    _, o, a = peek_transition(messages[0])
    size = transition_payload_size(o, a)
    lengths = {len(m) for m in messages}
    if lengths == {size}:
        blob = b"".join(messages)
    else:  # trailing CDR padding (rmw) or a wrong-sized message: check and cut to size
        bad = next((i for i, m in enumerate(messages) if not size <= len(m) <= size + 8), None)
        if bad is not None:
            raise BagError(
                f"Transition message {bad} has {len(messages[bad])} bytes, expected {size} "
                f"(observation_dim {o}, action_dim {a}); dimensions changed within the bag"
            )
        blob = b"".join(bytes(m[:size]) for m in messages)
    rec = np.frombuffer(blob, dtype=transition_dtype(o, a))
    _check_records(rec, o, a)
    arrays = TransitionArrays(
        first_index=int(rec["index"][0]),
        episode=rec["episode"].astype(np.uint32),
        step=rec["step"].astype(np.uint32),
        observations=rec["observation"].astype(np.float64),
        actions=rec["action"].astype(np.float64),
        rewards=rec["reward"].astype(np.float64),
        next_observations=rec["next_observation"].astype(np.float64),
        terminated=rec["terminated"].astype(bool),
        truncated=rec["truncated"].astype(bool),
    )
    return rec["index"].astype(np.uint64), arrays


def decode_transitions(messages: Sequence[bytes | memoryview]) -> TransitionArrays:
    """Bulk-decode Transition CDR messages into TransitionArrays (no continuity check)."""
    return decode_transitions_with_index(messages)[1]


def _check_records(rec: np.ndarray, o: int, a: int) -> None:
    """Raise BagError naming the first message whose CDR framing is inconsistent."""
    checks = (
        ("encapsulation header", rec["header"] != 0x0100),  # bytes 00 01 read little-endian
        ("observation length", rec["obs_len"] != o),
        ("action length", rec["act_len"] != a),
        ("next_observation length", rec["next_len"] != o),
        ("terminated flag", rec["terminated"] > 1),
        ("truncated flag", rec["truncated"] > 1),
    )
    for what, bad in checks:
        if bad.any():
            row = int(np.argmax(bad))
            raise BagError(f"Transition message {row} has an invalid {what} (dimensions {o}/{a} expected)")


# --------------------------------------------------------------------------- episodes, evaluations


def encode_episode(e: EpisodeResult) -> bytes:
    """CDR bytes of an EpisodeResult."""
    return serialize(new_message(EPISODE_TYPE, **episode_fields(e)), EPISODE_TYPE)


def decode_episode(data: bytes | memoryview) -> EpisodeResult:
    """An EpisodeResult from CDR bytes; BagError if they do not decode."""
    return episode_from_message(deserialize(data, EPISODE_TYPE))


def encode_evaluation(ev: EvaluationResult) -> bytes:
    """CDR bytes of an EvaluationResult (summary statistics filled in, NaN when empty)."""
    return serialize(new_message(EVALUATION_TYPE, **evaluation_fields(ev)), EVALUATION_TYPE)


def decode_evaluation(data: bytes | memoryview) -> EvaluationResult:
    """An EvaluationResult from CDR bytes; BagError if they do not decode."""
    return evaluation_from_message(deserialize(data, EVALUATION_TYPE))


# --------------------------------------------------------------------------- TransitionBatch

# (field, element dtype, values per row: None for one, else "obs" or "act")


def encode_batch(arrays: TransitionArrays, start: int, stop: int) -> bytes:
    """Rows [start, stop) of `arrays` as the CDR bytes of one TransitionBatch.

    The batch holds indices [first_index + start, first_index + stop); its array fields
    are flat and row-major, as `TransitionBatch.msg` documents.
    """
    if not 0 <= start <= stop <= len(arrays):
        raise ValueError(f"rows [{start}, {stop}) are not within the {len(arrays)} rows given")
    rows = slice(start, stop)
    columns = {
        name: np.ascontiguousarray(getattr(arrays, name)[rows], dtype=dtype).reshape(-1)
        for name, dtype, _ in BATCH_COLUMNS
    }
    msg = new_message(
        TRANSITION_BATCH_TYPE,
        first_index=int(arrays.first_index) + start,
        count=stop - start,
        observation_dim=arrays.observation_dim,
        action_dim=arrays.action_dim,
        **columns,
    )
    return serialize(msg, TRANSITION_BATCH_TYPE)


def _deserialize_batch(data: bytes | memoryview) -> Any:
    """The rosbags TransitionBatch of `data`, tolerating trailing bytes as rclpy does.

    rmw may hand over a buffer longer than the message (an empty batch from rclpy's
    `serialize_message` has 12 spare bytes), which `Typestore.deserialize_cdr` refuses.
    """
    typestore = get_typestore()
    msgdef = typestore.get_msgdef(TRANSITION_BATCH_TYPE)
    view = memoryview(data)
    msg, _ = msgdef.deserialize_cdr_le(view[_HEADER_LEN:], 0, msgdef.cls, typestore)
    return msg


def decode_batch(data: bytes | memoryview) -> TransitionArrays:
    """A TransitionBatch's CDR bytes as TransitionArrays (numpy views into `data`).

    Raises ContinuityError, with a one-line message, when the bytes are not a
    little-endian CDR TransitionBatch, are truncated, or their arrays do not have
    `count` rows of the dimensions the batch announces.
    """
    size = len(data)
    if size < _HEADER_LEN + 20 or bytes(data[:2]) != CDR_LE_HEADER[:2]:
        raise ContinuityError(f"TransitionBatch message is not little-endian CDR ({size} bytes)")
    first_index, count = struct.unpack_from("<QI", data, _HEADER_LEN)
    try:
        msg = _deserialize_batch(data)
    except Exception as exc:  # rosbags' generated decoders raise several types for malformed CDR
        raise ContinuityError(
            f"TransitionBatch at index {first_index} is truncated or malformed: "
            f"{size} bytes for {count} rows ({one_line(exc)})"
        ) from None
    return batch_from_message(msg, copy=False)
