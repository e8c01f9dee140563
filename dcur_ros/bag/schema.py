"""What makes a rosbag2 bag a dcur bag: its topics, their message types, its provenance.

The messages themselves (definitions, typestore, CDR codecs, conversions) live in
`dcur_ros.messages`, shared with the ROS nodes; this module keeps only what is specific
to bags: the three recorded topics and how the producer's provenance is stored in
metadata.yaml `custom_data` (string to string, structured values JSON-encoded) and in
the `dcur.provenance` MCAP metadata record written when a bag is opened.
"""

from __future__ import annotations

import json

import numpy as np

from dcur_ros.errors import BagError
from dcur_ros.messages.definitions import EPISODE_TYPE, EVALUATION_TYPE, TRANSITION_TYPE

TRANSITIONS_TOPIC = "/dcur/transitions"
EPISODES_TOPIC = "/dcur/episodes"
EVALUATIONS_TOPIC = "/dcur/evaluations"

#: The topics a dcur bag holds, and their message types.
TOPIC_TYPES: dict[str, str] = {
    TRANSITIONS_TOPIC: TRANSITION_TYPE,
    EPISODES_TOPIC: EPISODE_TYPE,
    EVALUATIONS_TOPIC: EVALUATION_TYPE,
}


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
