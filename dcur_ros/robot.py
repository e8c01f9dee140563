"""A robot that speaks only standard ROS 2 messages, described in a TOML file (`RobotSpec`).

The nodes package turns a spec into an environment (`dcur_nodes.robot_env.RobotEnv`): it
publishes each action as `std_msgs/Float64MultiArray` and takes the next observation from
`sensor_msgs/JointState` (positions, then velocities, in the declared joint order) or from
`std_msgs/Float64MultiArray`. An episode starts with a `std_srvs/Trigger` (or `Empty`) call.
The reward and the termination come from the user's function `module:function`, called as
`(observation, action, next_observation) -> (reward, terminated)`, or from a
`std_msgs/Float64` reward topic and a `std_msgs/Bool` done topic. A time limit in steps
truncates an episode, as gymnasium's TimeLimit does. This module has no rclpy: the launcher
validates a spec before any node starts.

An example, for the stand-in of `examples/standard_robot.py`:

```toml
name = "reacher"
namespace = "/robot1"             # the topics below resolve in it; the policy node's names
observation = "observation"       # std_msgs/Float64MultiArray (or joint_states with joints = [...])
observation_dim = 10
action = "action"
action_low = [-1.0, -1.0]
action_high = [1.0, 1.0]
reset = "reset"                   # std_srvs/Trigger
reward_topic = "reward"           # or reward_function = "my_robot.rewards:reach"
done_topic = "done"
max_episode_steps = 50
```
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

ROBOT_ENV_PREFIX = "robot:"
"""A robot's environment id is `robot:<name>`, which no gymnasium id can be."""

OBSERVATION_TYPES = ("std_msgs/Float64MultiArray", "sensor_msgs/JointState")
RESET_TYPES = ("std_srvs/Trigger", "std_srvs/Empty")

RewardFunction = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[float, bool]]


class RobotSpecError(DcurError):
    """A robot spec is missing, does not parse, or does not describe a usable robot."""


class RobotTimeout(DcurError):
    """A robot's topic or service went silent."""


@dataclass(frozen=True)
class RobotSpec:
    """How a robot's standard topics and services become an environment."""

    name: str
    """The robot's name; its environment id is `robot:<name>`."""
    action_low: tuple[float, ...]
    """Lower action bound per component; an action is clipped into the bounds before it is sent."""
    action_high: tuple[float, ...]
    """Upper action bound per component."""
    max_episode_steps: int
    """The time limit in steps: the step that reaches it truncates the episode."""
    namespace: str = "/"
    """The ROS namespace that relative topic and service names resolve in."""
    test_namespace: str = ""
    """Where test episodes run: a second robot (or simulator) of the same kind. Empty: the same
    robot, between training steps (its test episodes then run inline)."""
    observation: str = "observation"
    """The observation topic."""
    observation_type: str = "std_msgs/Float64MultiArray"
    """std_msgs/Float64MultiArray (one value per component) or sensor_msgs/JointState."""
    observation_dim: int = 0
    """Components of an observation; with JointState, 2 x the joints (positions, then velocities)."""
    joints: tuple[str, ...] = ()
    """With JointState: the joints, in the order the observation lists them."""
    action: str = "action"
    """The action topic (std_msgs/Float64MultiArray)."""
    reset: str = "reset"
    """The service that starts an episode."""
    reset_type: str = "std_srvs/Trigger"
    """std_srvs/Trigger (its success is checked) or std_srvs/Empty."""
    reward_function: str = ""
    """`module:function`, called as (observation, action, next_observation) -> (reward, terminated)."""
    reward_topic: str = ""
    """A std_msgs/Float64 reward topic, one message per step (with done_topic, instead of a function)."""
    done_topic: str = ""
    """A std_msgs/Bool topic, one message per step: True when the episode terminated."""
    control_rate: float = 0.0
    """0: after each action, wait for the next observation (exact against a synchronous
    simulator). HZ > 0: hold a fixed period and take the latest observation (a robot in real
    time; not exact)."""
    timeout: float = 10.0
    """Seconds to wait for an observation, a reward or the reset service before failing."""
    source: str = field(default="", compare=False)
    """The file the spec was read from (for messages)."""

    def __post_init__(self) -> None:
        where = f"robot spec {self.source or self.name!r}"
        if not self.name or not self.name.replace("_", "").replace("-", "").isalnum():
            raise RobotSpecError(f"{where}: name must be letters, digits, '-' or '_', got {self.name!r}")
        if self.observation_type not in OBSERVATION_TYPES:
            raise RobotSpecError(f"{where}: observation_type is one of {', '.join(OBSERVATION_TYPES)}, "
                                 f"got {self.observation_type!r}")
        if self.observation_type == "sensor_msgs/JointState":
            if not self.joints:
                raise RobotSpecError(f"{where}: a JointState observation needs joints = [...]")
            if len(set(self.joints)) != len(self.joints):
                raise RobotSpecError(f"{where}: joints are listed twice: {list(self.joints)}")
            if self.observation_dim not in (0, 2 * len(self.joints)):
                raise RobotSpecError(f"{where}: observation_dim {self.observation_dim} is not 2 x "
                                     f"{len(self.joints)} joints")
        elif self.observation_dim <= 0:
            raise RobotSpecError(f"{where}: a Float64MultiArray observation needs observation_dim > 0")
        if len(self.action_low) != len(self.action_high) or not self.action_low:
            raise RobotSpecError(f"{where}: action_low and action_high need the same, non-zero length")
        if not all(math.isfinite(lo) and math.isfinite(hi) and lo < hi
                   for lo, hi in zip(self.action_low, self.action_high, strict=True)):
            raise RobotSpecError(f"{where}: every action bound must be finite, with low < high")
        if self.reset_type not in RESET_TYPES:
            raise RobotSpecError(f"{where}: reset_type is one of {', '.join(RESET_TYPES)}, "
                                 f"got {self.reset_type!r}")
        topics = bool(self.reward_topic) + bool(self.done_topic)
        if bool(self.reward_function) == bool(topics) or topics == 1:
            raise RobotSpecError(f"{where}: give either reward_function, or both reward_topic and done_topic")
        if self.max_episode_steps <= 0:
            raise RobotSpecError(f"{where}: max_episode_steps must be positive")
        if self.control_rate < 0 or self.timeout <= 0:
            raise RobotSpecError(f"{where}: control_rate must be >= 0 and timeout > 0")

    @property
    def env_id(self) -> str:
        return ROBOT_ENV_PREFIX + self.name

    @property
    def dim(self) -> int:
        """Components of an observation."""
        return 2 * len(self.joints) if self.joints else self.observation_dim

    def env_spec(self) -> EnvSpec:
        """The environment's spaces and time limit, as a bag's provenance records them."""
        return EnvSpec(env_id=self.env_id, observation_dim=self.dim, action_dim=len(self.action_low),
                       action_low=self.action_low, action_high=self.action_high,
                       max_episode_steps=self.max_episode_steps)

    def reward(self) -> RewardFunction | None:
        """The user's reward function, imported, or None when the reward comes from topics."""
        return load_reward_function(self.reward_function) if self.reward_function else None

    def for_tests(self) -> RobotSpec:
        """The spec of the robot that runs test episodes (itself, or the one in test_namespace)."""
        if not self.test_namespace:
            return self
        return RobotSpec(**{f.name: getattr(self, f.name) for f in fields(self)} | {
            "namespace": self.test_namespace, "test_namespace": ""})


def _string(value: object) -> str:
    if not isinstance(value, str):
        raise TypeError(value)
    return value


def _integer(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(value)
    return value


def _floats(value: object) -> tuple[float, ...]:
    if not isinstance(value, list):
        raise TypeError(value)
    return tuple(float(x) for x in value)


def _strings(value: object) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise TypeError(value)
    return tuple(_string(x) for x in value)


_KEY_TYPES: dict[str, tuple[str, Callable[[object], Any]]] = {
    "action_low": ("a list of numbers", _floats), "action_high": ("a list of numbers", _floats),
    "joints": ("a list of joint names", _strings), "observation_dim": ("an integer", _integer),
    "max_episode_steps": ("an integer", _integer), "control_rate": ("a number", float),
    "timeout": ("a number", float),
}


def full_name(namespace: str, name: str) -> str:
    """`name` resolved in `namespace` (an absolute name stays as it is)."""
    return name if name.startswith("/") else f"{namespace.rstrip('/')}/{name}"


def joint_observation(names: list[str], positions: list[float], velocities: list[float],
                      joints: tuple[str, ...]) -> np.ndarray | None:
    """The observation a JointState gives: positions, then velocities, of `joints` in that order.

    None when the message lacks one of the joints or its velocity (a JointState of other joints).
    """
    index = {name: i for i, name in enumerate(names)}
    try:
        rows = [index[name] for name in joints]
        return np.asarray([positions[i] for i in rows] + [velocities[i] for i in rows], dtype=np.float64)
    except (KeyError, IndexError):
        return None


def load_robot_spec(path: Path | str) -> RobotSpec:
    """Read and check a robot spec (TOML); every problem is one RobotSpecError line."""
    path = Path(path)
    if not path.is_file():
        raise RobotSpecError(f"robot spec {path} does not exist")
    try:
        document = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise RobotSpecError(f"robot spec {path} does not parse: {exc}") from None
    return robot_spec_from_dict(document, source=str(path))


def robot_spec_from_dict(document: dict[str, Any], source: str = "") -> RobotSpec:
    """A RobotSpec from the keys of a spec file, with one-line errors for unknown or mistyped keys."""
    known = {f.name: f for f in fields(RobotSpec) if f.name != "source"}
    unknown = sorted(set(document) - set(known))
    where = f"robot spec {source}" if source else "robot spec"
    if unknown:
        raise RobotSpecError(f"{where}: unknown keys {unknown} (known: {', '.join(known)})")
    required = ("name", "action_low", "action_high", "max_episode_steps")
    missing = [name for name in required if name not in document]
    if missing:
        raise RobotSpecError(f"{where}: missing {', '.join(missing)}")
    values: dict[str, Any] = {}
    for key, value in document.items():
        kind, convert = _KEY_TYPES.get(key, ("a string", _string))
        try:
            values[key] = convert(value)
        except (TypeError, ValueError):
            raise RobotSpecError(f"{where}: {key} must be {kind}, got {value!r}") from None
    return RobotSpec(**values, source=source)


def load_reward_function(text: str) -> RewardFunction:
    """Import `module:function` (the module on sys.path, or a path to a .py file before the colon)."""
    module_name, _, function_name = text.rpartition(":")
    if not module_name or not function_name:
        raise RobotSpecError(f"reward_function must be module:function, got {text!r}")
    try:
        if module_name.endswith(".py"):
            spec = importlib.util.spec_from_file_location(Path(module_name).stem, module_name)
            if spec is None or spec.loader is None:
                raise ImportError(f"cannot load {module_name}")
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module(module_name)
    except (ImportError, OSError) as exc:
        raise RobotSpecError(f"reward_function {text!r}: cannot import {module_name}: {exc}") from None
    function = getattr(module, function_name, None)
    if not callable(function):
        raise RobotSpecError(f"reward_function {text!r}: {module_name} has no function {function_name}")
    return function


def call_reward(function: RewardFunction, observation: np.ndarray, action: np.ndarray,
                next_observation: np.ndarray) -> tuple[float, bool]:
    """The user's reward and termination for one step, checked: a finite float and a bool."""
    try:
        reward, terminated = function(observation, action, next_observation)
        reward = float(reward)
    except Exception as exc:  # the user's code: any failure is theirs, reported in one line
        raise RobotSpecError(f"reward_function failed: {type(exc).__name__}: {exc}") from None
    if not math.isfinite(reward):
        raise RobotSpecError(f"reward_function returned a reward that is not finite: {reward}")
    return reward, bool(terminated)
