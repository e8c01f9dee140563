"""Where the `dcur_interfaces` message definitions live, and the typestore built from them.

The canonical `.msg`/`.srv` files are the ROS interface package `msg_defs/dcur_interfaces`
(built into the venv by `scripts/setup.sh`). The library needs the same text without a
ROS build: a bag embeds each definition, and rosbags' typestore computes the wire format
and RIHS01 hashes from it. So the package ships them as package data under
`dcur_ros/messages/interfaces/` (in a source checkout a directory symlink to
`msg_defs/dcur_interfaces`; in a wheel the copied files), and every lookup goes through
`interfaces_dir()`: there is exactly one set of definitions, found the same way in a
checkout, an editable install and an installed wheel.
"""

from __future__ import annotations

import functools
from pathlib import Path

from rosbags.typesys import Stores, get_types_from_msg
from rosbags.typesys import get_typestore as _rosbags_typestore
from rosbags.typesys.store import Typestore

from dcur_ros.errors import DcurError

INTERFACE_PACKAGE = "dcur_interfaces"
#: The interface package as shipped inside dcur_ros (symlink in a checkout, files in a wheel).
INTERFACES_DIR = Path(__file__).resolve().parent / "interfaces"

TRANSITION_TYPE = "dcur_interfaces/msg/Transition"
TRANSITION_BATCH_TYPE = "dcur_interfaces/msg/TransitionBatch"
EPISODE_TYPE = "dcur_interfaces/msg/EpisodeResult"
EVALUATION_TYPE = "dcur_interfaces/msg/EvaluationResult"
CURRICULUM_WINDOW_TYPE = "dcur_interfaces/msg/CurriculumWindow"
STUDENT_PROGRESS_TYPE = "dcur_interfaces/msg/StudentProgress"
PLAYER_INFO_TYPE = "dcur_interfaces/msg/PlayerInfo"


def interfaces_dir() -> Path:
    """The `dcur_interfaces` package directory (with `msg/` and `srv/`); DcurError if absent."""
    if not (INTERFACES_DIR / "msg").is_dir():
        raise DcurError(
            f"message definitions not found: {INTERFACES_DIR / 'msg'} is not a directory "
            "(a broken install of dcur-ros?)"
        )
    return INTERFACES_DIR


def message_names() -> tuple[str, ...]:
    """The full type names of every message of the interface package, sorted."""
    return tuple(
        f"{INTERFACE_PACKAGE}/msg/{path.stem}" for path in sorted((interfaces_dir() / "msg").glob("*.msg"))
    )


def message_definition(msgtype: str) -> str:
    """The `.msg` text of `dcur_interfaces/msg/<Name>` (or of just `<Name>`); DcurError if unknown."""
    name = msgtype.rsplit("/", 1)[-1]
    path = interfaces_dir() / "msg" / f"{name}.msg"
    if not path.is_file():
        raise DcurError(f"no message definition {msgtype!r} in {path.parent}")
    return path.read_text()


@functools.cache
def get_typestore() -> Typestore:
    """rosbags' ROS 2 Jazzy typestore with every `dcur_interfaces` message registered (cached).

    The same store serves bags (connections carry its definitions) and the CDR codecs,
    so a bag, a ROS topic and the library agree on every byte.
    """
    typestore = _rosbags_typestore(Stores.ROS2_JAZZY)
    types: dict[str, object] = {}
    for msgtype in message_names():
        types.update(get_types_from_msg(message_definition(msgtype), msgtype))
    missing = {TRANSITION_TYPE, TRANSITION_BATCH_TYPE, EPISODE_TYPE, EVALUATION_TYPE} - types.keys()
    if missing:
        raise DcurError(f"{interfaces_dir() / 'msg'} lacks {', '.join(sorted(missing))}")
    typestore.register(types)  # type: ignore[arg-type]
    return typestore
