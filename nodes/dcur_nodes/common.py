"""What every dcur-ros node shares: start-up, parameters, shutdown on signals, QoS, conversions."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from dcur_ros.config import RunConfig
from dcur_ros.errors import DcurError, one_line
from dcur_ros.launch.environment import apply_localhost_defaults
from dcur_ros.launch.nodes import NodeKind, NodeParameter, config_from_parameters, hyperparameter_parameters
from dcur_ros.messages import fill_episode, fill_evaluation, transition_from_message
from dcur_ros.run import check_intruder_policy
from dcur_ros.transitions import EpisodeResult, EvaluationResult, Transition

OBSERVER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""Topics published for anyone watching (rqt, Foxglove, a user's node); nothing the run records reads them."""

LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""The latest value, delivered to late subscribers too (status topics)."""

_UNSET_TYPES = {
    "string": Parameter.Type.STRING, "integer": Parameter.Type.INTEGER, "double": Parameter.Type.DOUBLE,
    "bool": Parameter.Type.BOOL, "string_array": Parameter.Type.STRING_ARRAY,
    "integer_array": Parameter.Type.INTEGER_ARRAY, "double_array": Parameter.Type.DOUBLE_ARRAY,
}


class StopFlag:
    """Set by SIGINT or SIGTERM, so a node's loop can finish and close cleanly.

    Until the node calls `defer` (when its work begins), a signal interrupts it at once with
    KeyboardInterrupt instead: a node still starting (importing torch, waiting for a service)
    has nothing to finish, and one whose launcher died must not outlive its run by the rest
    of its start-up.
    """

    def __init__(self) -> None:
        self._event = threading.Event()
        self._deferred = False
        self.signal_name = ""

    def defer(self) -> None:
        """From now on a signal only sets the flag, and the node's loop stops at its next check."""
        self._deferred = True
        if self:
            raise KeyboardInterrupt

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._handle)

    def _handle(self, signum: int, _frame: object) -> None:
        self.signal_name = signal.Signals(signum).name
        self._event.set()
        if not self._deferred:
            raise KeyboardInterrupt

    def set(self) -> None:
        self._event.set()

    def __bool__(self) -> bool:
        return self._event.is_set()


def init_ros(args: list[str] | None = None) -> StopFlag:
    """rclpy.init with our own signal handling and the localhost DDS defaults."""
    apply_localhost_defaults()
    rclpy.init(args=sys.argv if args is None else args, signal_handler_options=SignalHandlerOptions.NO)
    stop = StopFlag()
    stop.install()
    return stop


def shutdown_ros(node: Node | None) -> None:
    if node is not None:
        node.destroy_node()
    if rclpy.ok():
        rclpy.try_shutdown()


def spin_until(node: Node, condition: Callable[[], bool], stop: StopFlag, timeout_s: float | None,
               what: str, executor: rclpy.executors.Executor | None = None) -> None:
    """Spin `node` until `condition()` holds; raise TimeoutError naming `what`."""
    import time

    from dcur_ros.errors import NodeDied

    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    spin = executor.spin_once if executor is not None else (lambda timeout_sec: rclpy.spin_once(
        node, timeout_sec=timeout_sec))
    while not condition():
        if stop:
            raise KeyboardInterrupt
        if deadline is not None and time.monotonic() > deadline:
            raise NodeDied(f"timed out after {timeout_s:.0f} s waiting for {what}")
        spin(timeout_sec=0.05)


def declare_parameters(node: Node, params: Sequence[NodeParameter]) -> dict[str, Any]:
    """Declare `params` (read-only, described) on `node`; their values, from the parameters given.

    A value of the wrong type (`gamma: 1` for a double) is a DcurError naming the parameter.
    """
    values: dict[str, Any] = {}
    for param in params:
        descriptor = ParameterDescriptor(description=param.description, read_only=True)
        default = _UNSET_TYPES[param.type] if param.default is None else param.default
        try:
            node.declare_parameter(param.name, default, descriptor)
        except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
            raise DcurError(f"parameter {param.name} of node {node.get_name()} must be a {param.type}: "
                            f"{one_line(exc)}") from None
        value = node.get_parameter_or(param.name).value  # an unset optional (declared without a value): None
        values[param.name] = list(value) if param.type.endswith("_array") and value is not None else value
    if "intruders" in values:  # checked before any stream is read
        check_intruder_policy(values["intruders"], f"parameter intruders of node {node.get_name()}")
    return values


def declare_run_parameters(node: Node, kind: NodeKind,
                           algos: Sequence[str]) -> tuple[dict[str, Any], RunConfig]:
    """Declare a teacher's or student's parameters (its own, then its algorithm's hyperparameters).

    Returns the values and the validated RunConfig they describe.
    """
    values = declare_parameters(node, kind.parameters)
    algo = str(values["algo"])
    if algo not in algos:
        raise DcurError(f"parameter algo is one of {', '.join(algos)}, got {algo!r}")
    values.update(declare_parameters(node, hyperparameter_parameters(algo)))
    refuse_undeclared(node)
    return values, config_from_parameters(algo, values)


def refuse_undeclared(node: Node) -> None:
    """Fail on a parameter given to `node` that it does not have (a misspelled name in a YAML, say)."""
    given = getattr(node, "_parameter_overrides", {})
    unknown = sorted(name for name in given if not node.has_parameter(name) and name != "use_sim_time")
    if unknown:
        raise DcurError(f"node {node.get_name()} has no parameter {', '.join(unknown)} (its parameters: "
                        f"dcur node {node.get_name()} --help)")


def require(values: dict[str, Any], name: str, node: str) -> Any:
    """Return a required string parameter's value; DcurError when it is empty."""
    value = values[name]
    if value in ("", None):
        raise DcurError(f"node {node} needs the parameter {name} (-p {name}:=... or a --params-file)")
    return value


def run_node(label: str, body: Callable[[StopFlag], int | None], args: list[str] | None = None) -> int:
    """Start rclpy with `args` (None: sys.argv), run `body`, shut down; errors are one line.

    The exit code is `body`'s (0 if None), 2 for a DcurError, 130 for Ctrl-C or SIGTERM.
    """
    try:
        stop = init_ros(args)
    except Exception as exc:  # rclpy reports bad --ros-args as RCLError and friends
        print(f"dcur {label}: error: {one_line(exc)}", file=sys.stderr, flush=True)
        return 2
    try:
        return int(body(stop) or 0)
    except DcurError as exc:
        print(f"dcur {label}: error: {exc}", file=sys.stderr, flush=True)
        return 2
    except KeyboardInterrupt:
        return 130
    finally:
        if rclpy.ok():
            rclpy.try_shutdown()


def transition_from_msg(msg: TransitionMsg) -> Transition:
    return transition_from_message(msg)


def episode_to_msg(e: EpisodeResult) -> EpisodeResultMsg:
    return fill_episode(EpisodeResultMsg(), e)


def evaluation_to_msg(e: EvaluationResult) -> EvaluationResultMsg:
    return fill_evaluation(EvaluationResultMsg(), e)
