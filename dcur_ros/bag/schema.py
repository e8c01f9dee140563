"""Message types, topics and CDR codecs of dcur bags.

The typestore is rosbags' ROS 2 Jazzy store with the `dcur_interfaces` messages
registered from the `.msg` files of `msg_defs/dcur_interfaces/msg`, so a bag
carries the same definitions (and RIHS01 hashes) as the ROS interface package.

`Transition` is the hot path: it has a hand-written little-endian CDR codec
(`encode_transition`, `decode_transitions`) that is byte-identical to rosbags'
and rclpy's serialization and decodes a whole bag's worth of messages with one
numpy structured view instead of one Python object per message.

CDR layout of `dcur_interfaces/msg/Transition` (offsets relative to the
payload, which starts after the 4-byte encapsulation header `00 01 00 00`;
o = observation_dim, a = action_dim)::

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
import json
import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from dcur_ros.errors import BagError
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition, TransitionArrays

INTERFACE_PACKAGE = "dcur_interfaces"
MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / INTERFACE_PACKAGE / "msg"

TRANSITION_TYPE = "dcur_interfaces/msg/Transition"
EPISODE_TYPE = "dcur_interfaces/msg/EpisodeResult"
EVALUATION_TYPE = "dcur_interfaces/msg/EvaluationResult"

TRANSITIONS_TOPIC = "/dcur/transitions"
EPISODES_TOPIC = "/dcur/episodes"
EVALUATIONS_TOPIC = "/dcur/evaluations"

#: The topics a dcur bag holds, and their message types.
TOPIC_TYPES: dict[str, str] = {
    TRANSITIONS_TOPIC: TRANSITION_TYPE,
    EPISODES_TOPIC: EPISODE_TYPE,
    EVALUATIONS_TOPIC: EVALUATION_TYPE,
}

#: Little-endian plain CDR encapsulation header.
CDR_LE_HEADER = b"\x00\x01\x00\x00"
_HEADER_LEN = 4


@functools.cache
def get_dcur_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore with every `dcur_interfaces` message registered (cached)."""
    if not MSG_DIR.is_dir():
        raise BagError(f"message definitions not found: {MSG_DIR} is not a directory")
    typestore = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for msg_file in sorted(MSG_DIR.glob("*.msg")):
        types.update(get_types_from_msg(msg_file.read_text(), f"{INTERFACE_PACKAGE}/msg/{msg_file.stem}"))
    if TRANSITION_TYPE not in types:
        raise BagError(f"{MSG_DIR} has no Transition.msg")
    typestore.register(types)
    return typestore


# --------------------------------------------------------------------------- Transition CDR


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


def encode_transition(t: Transition) -> bytes:
    """Serialize a Transition to little-endian CDR (byte-identical to rosbags/rclpy)."""
    obs = np.ascontiguousarray(t.observation, dtype="<f8").ravel()
    act = np.ascontiguousarray(t.action, dtype="<f8").ravel()
    nxt = np.ascontiguousarray(t.next_observation, dtype="<f8").ravel()
    o, a = obs.shape[0], act.shape[0]
    if nxt.shape[0] != o:
        raise ValueError(f"next_observation has {nxt.shape[0]} values, observation has {o}")
    return b"".join(
        (
            CDR_LE_HEADER,
            struct.pack("<QIII4x", t.index, t.episode, t.step, o),
            obs.tobytes(),
            struct.pack("<I4x", a),
            act.tobytes(),
            struct.pack("<dI4x", t.reward, o),
            nxt.tobytes(),
            struct.pack("<??", bool(t.terminated), bool(t.truncated)),
        )
    )


def decode_transition(data: bytes | memoryview) -> Transition:
    """Deserialize one Transition CDR message."""
    arrays = decode_transitions([data])
    return Transition(
        index=int(arrays.first_index),
        episode=int(arrays.episode[0]),
        step=int(arrays.step[0]),
        observation=arrays.observations[0].copy(),
        action=arrays.actions[0].copy(),
        reward=float(arrays.rewards[0]),
        next_observation=arrays.next_observations[0].copy(),
        terminated=bool(arrays.terminated[0]),
        truncated=bool(arrays.truncated[0]),
    )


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


# --------------------------------------------------------------------------- other messages


def transition_to_msg(t: Transition) -> Any:
    """The rosbags message object of a Transition."""
    cls = get_dcur_typestore().types[TRANSITION_TYPE]
    return cls(
        index=int(t.index),
        episode=int(t.episode),
        step=int(t.step),
        observation=np.asarray(t.observation, dtype=np.float64).ravel(),
        action=np.asarray(t.action, dtype=np.float64).ravel(),
        reward=float(t.reward),
        next_observation=np.asarray(t.next_observation, dtype=np.float64).ravel(),
        terminated=bool(t.terminated),
        truncated=bool(t.truncated),
    )


def transition_from_msg(msg: Any) -> Transition:
    """A Transition from a rosbags (or rclpy-like) message object."""
    return Transition(
        index=int(msg.index),
        episode=int(msg.episode),
        step=int(msg.step),
        observation=np.asarray(msg.observation, dtype=np.float64).copy(),
        action=np.asarray(msg.action, dtype=np.float64).copy(),
        reward=float(msg.reward),
        next_observation=np.asarray(msg.next_observation, dtype=np.float64).copy(),
        terminated=bool(msg.terminated),
        truncated=bool(msg.truncated),
    )


def episode_to_msg(e: EpisodeResult) -> Any:
    """The rosbags message object of an EpisodeResult."""
    cls = get_dcur_typestore().types[EPISODE_TYPE]
    return cls(
        episode=int(e.episode),
        episode_return=float(e.episode_return),
        length=int(e.length),
        first_index=int(e.first_index),
        end_index=int(e.end_index),
        terminated=bool(e.terminated),
        truncated=bool(e.truncated),
        wall_time=float(e.wall_time),
    )


def episode_from_msg(msg: Any) -> EpisodeResult:
    """An EpisodeResult from a message object."""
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


def evaluation_to_msg(ev: EvaluationResult) -> Any:
    """The rosbags message object of an EvaluationResult (summary statistics filled in)."""
    cls = get_dcur_typestore().types[EVALUATION_TYPE]
    returns = np.asarray(ev.episode_returns, dtype=np.float64)
    lengths = np.asarray(ev.episode_lengths, dtype=np.uint32)
    has = returns.size > 0
    return cls(
        epoch=int(ev.epoch),
        env_steps=int(ev.env_steps),
        gradient_steps=int(ev.gradient_steps),
        episode_returns=returns,
        episode_lengths=lengths,
        mean_return=ev.mean_return if has else float("nan"),
        std_return=ev.std_return if has else float("nan"),
        min_return=ev.min_return if has else float("nan"),
        max_return=ev.max_return if has else float("nan"),
        mean_length=ev.mean_length if lengths.size else float("nan"),
        wall_time=float(ev.wall_time),
    )


def evaluation_from_msg(msg: Any) -> EvaluationResult:
    """An EvaluationResult from a message object (statistics are recomputed by the dataclass)."""
    return EvaluationResult(
        epoch=int(msg.epoch),
        env_steps=int(msg.env_steps),
        gradient_steps=int(msg.gradient_steps),
        episode_returns=tuple(float(x) for x in msg.episode_returns),
        episode_lengths=tuple(int(x) for x in msg.episode_lengths),
        wall_time=float(msg.wall_time),
    )


def serialize(msg: Any, msgtype: str) -> bytes:
    """CDR bytes of a rosbags message object."""
    return bytes(get_dcur_typestore().serialize_cdr(msg, msgtype))


def deserialize(data: bytes | memoryview, msgtype: str) -> Any:
    """A rosbags message object from CDR bytes; BagError if they do not decode."""
    try:
        return get_dcur_typestore().deserialize_cdr(bytes(data), msgtype)
    except Exception as exc:  # rosbags raises several types for malformed CDR
        raise BagError(f"cannot decode {msgtype} message ({len(data)} bytes): {exc}") from None


def encode_episode(e: EpisodeResult) -> bytes:
    """CDR bytes of an EpisodeResult."""
    return serialize(episode_to_msg(e), EPISODE_TYPE)


def encode_evaluation(ev: EvaluationResult) -> bytes:
    """CDR bytes of an EvaluationResult."""
    return serialize(evaluation_to_msg(ev), EVALUATION_TYPE)


def decode_episode(data: bytes | memoryview) -> EpisodeResult:
    """An EpisodeResult from CDR bytes."""
    return episode_from_msg(deserialize(data, EPISODE_TYPE))


def decode_evaluation(data: bytes | memoryview) -> EvaluationResult:
    """An EvaluationResult from CDR bytes."""
    return evaluation_from_msg(deserialize(data, EVALUATION_TYPE))


# --------------------------------------------------------------------------- provenance

PROVENANCE_PREFIX = "dcur."
#: Provenance keys that every dcur bag documents (metadata.yaml `custom_data`).
PROVENANCE_KEYS = (
    "dcur.env_id",
    "dcur.observation_dim",
    "dcur.action_dim",
    "dcur.action_low",
    "dcur.action_high",
    "dcur.seed",
    "dcur.algo",
    "dcur.hyperparameters",
    "dcur.version",
    "dcur.producer",
)
_INT_KEYS = {"dcur.observation_dim", "dcur.action_dim", "dcur.seed", "dcur.max_episode_steps"}
_FLOATS_KEYS = {"dcur.action_low", "dcur.action_high"}
_JSON_KEYS = {"dcur.hyperparameters"}
#: Name of the MCAP metadata record that holds the provenance from the moment a bag is opened.
PROVENANCE_RECORD = "dcur.provenance"


def canonical_key(key: str) -> str:
    """`env_id` -> `dcur.env_id` for the documented keys; any other key is kept as given."""
    return PROVENANCE_PREFIX + key if PROVENANCE_PREFIX + key in PROVENANCE_KEYS else key


def encode_provenance(provenance: dict[str, object]) -> dict[str, str]:
    """Provenance to metadata.yaml `custom_data`: strings kept, anything else JSON-encoded."""
    out: dict[str, str] = {}
    for key, value in provenance.items():
        if not isinstance(key, str) or not key:
            raise BagError(f"provenance key {key!r} is not a non-empty string")
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif isinstance(value, np.generic):
            value = value.item()
        elif isinstance(value, tuple):
            value = list(value)
        try:
            text = value if isinstance(value, str) else json.dumps(value, sort_keys=True)
        except (TypeError, ValueError) as exc:
            raise BagError(f"provenance value of {key!r} is not JSON-serializable: {exc}") from None
        out[canonical_key(key)] = text
    return out


def decode_provenance(custom_data: dict[str, str] | None) -> dict[str, object]:
    """metadata.yaml `custom_data` to provenance: documented keys typed, others kept as strings.

    `dcur.observation_dim`, `dcur.action_dim`, `dcur.seed` (and `dcur.max_episode_steps`,
    which the ROS logger adds) -> int; `dcur.action_low/high`
    -> tuple of float; `dcur.hyperparameters` -> dict (JSON). Raises BagError if one
    of those does not parse.
    """
    out: dict[str, object] = {}
    for key, text in (custom_data or {}).items():
        value: object = text
        try:
            if key in _INT_KEYS:
                value = int(json.loads(text))
            elif key in _FLOATS_KEYS:
                value = tuple(float(x) for x in json.loads(text))
            elif key in _JSON_KEYS:
                value = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise BagError(f"provenance {key} = {text!r} does not parse: {exc}") from None
        out[str(key)] = value
    return out
