"""rosbag2 (MCAP) bags of a producer's history: writer, fast loader, info/verify/recover.

Pure Python on `rosbags` and `mcap`; never imports rclpy. The messages' definitions and
CDR codecs are `dcur_ros.messages`, shared with the nodes. See `writer.py` for how a
bag survives a killed writer and `recover.py` for how it is rebuilt.
"""

from dcur_ros.bag.reader import (
    BagInfo,
    TeacherBag,
    TopicInfo,
    load_teacher_bag,
    load_transitions,
    open_bag,
    read_episodes,
    read_evaluations,
)
from dcur_ros.bag.recover import RecoverReport, recover_bag
from dcur_ros.bag.schema import EPISODES_TOPIC, EVALUATIONS_TOPIC, TOPIC_TYPES, TRANSITIONS_TOPIC
from dcur_ros.bag.verify import VerifyReport, verify_bag
from dcur_ros.bag.writer import BagWriter

__all__ = [
    "EPISODES_TOPIC",
    "EVALUATIONS_TOPIC",
    "TOPIC_TYPES",
    "TRANSITIONS_TOPIC",
    "BagInfo",
    "BagWriter",
    "RecoverReport",
    "TeacherBag",
    "TopicInfo",
    "VerifyReport",
    "load_teacher_bag",
    "load_transitions",
    "open_bag",
    "read_episodes",
    "read_evaluations",
    "recover_bag",
    "verify_bag",
]
