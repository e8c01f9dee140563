"""The dcur_interfaces messages for the library: definitions, CDR codecs, conversions.

One home for everything that touches the wire format, used alike by the ROS nodes
(which publish and receive CDR bytes or rclpy message objects) and by bags (which store
the same CDR bytes): `definitions` finds the `.msg` files shipped inside the package and
builds rosbags' typestore from them, `cdr` turns the dataclasses of
`dcur_ros.transitions` into bytes and back, and `convert` copies them to and from
message objects of either rclpy or rosbags. Nothing here imports rclpy.
"""

from dcur_ros.messages.cdr import (
    CDR_LE_HEADER,
    decode_batch,
    decode_episode,
    decode_evaluation,
    decode_transition,
    decode_transitions,
    decode_transitions_with_index,
    deserialize,
    encode_batch,
    encode_episode,
    encode_evaluation,
    encode_transition,
    is_little_endian_cdr,
    new_message,
    peek_transition,
    sequence_number,
    serialize,
    transition_dtype,
    transition_payload_size,
)
from dcur_ros.messages.convert import (
    batch_from_message,
    episode_from_message,
    evaluation_from_message,
    fill_batch,
    fill_episode,
    fill_evaluation,
    fill_transition,
    transition_from_message,
)
from dcur_ros.messages.definitions import (
    CURRICULUM_WINDOW_TYPE,
    EPISODE_TYPE,
    EVALUATION_TYPE,
    INTERFACE_PACKAGE,
    PLAYER_INFO_TYPE,
    STUDENT_PROGRESS_TYPE,
    TRANSITION_BATCH_TYPE,
    TRANSITION_TYPE,
    get_typestore,
    interfaces_dir,
    message_definition,
    message_names,
)

__all__ = [
    "CDR_LE_HEADER",
    "CURRICULUM_WINDOW_TYPE",
    "EPISODE_TYPE",
    "EVALUATION_TYPE",
    "INTERFACE_PACKAGE",
    "PLAYER_INFO_TYPE",
    "STUDENT_PROGRESS_TYPE",
    "TRANSITION_BATCH_TYPE",
    "TRANSITION_TYPE",
    "batch_from_message",
    "decode_batch",
    "decode_episode",
    "decode_evaluation",
    "decode_transition",
    "decode_transitions",
    "decode_transitions_with_index",
    "deserialize",
    "encode_batch",
    "encode_episode",
    "encode_evaluation",
    "encode_transition",
    "episode_from_message",
    "evaluation_from_message",
    "fill_batch",
    "fill_episode",
    "fill_evaluation",
    "fill_transition",
    "get_typestore",
    "interfaces_dir",
    "is_little_endian_cdr",
    "message_definition",
    "message_names",
    "new_message",
    "peek_transition",
    "sequence_number",
    "serialize",
    "transition_dtype",
    "transition_from_message",
    "transition_payload_size",
]
