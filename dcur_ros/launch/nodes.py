"""The nodes of dcur-ros as data: their names, their ROS parameters, their command lines.

One place says what each node is configured by, for everyone who needs to know:
the nodes declare exactly these parameters (with these descriptions, read-only);
the launchers write them to a parameters YAML file and start each node with
`--ros-args -r __ns:=NAMESPACE --params-file FILE`; `dcur node NAME --help` lists them;
`dcur teach --print-nodes` prints the command lines, so a robot's own launch system
can start the nodes instead. Nothing here imports rclpy.

The teacher and the student are also configured by every hyperparameter of their
run: `train.<field>` for the loop and `<algo>.<field>` (say `td3.gamma`) for the
algorithm, one parameter per field of `dcur_ros.config`, with the field's doc as its
description. Unset optional fields (a SAC `target_entropy` of None) are declared
without a value.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from dcur_ros.config import (
    LEARN_ALGOS,
    TEACH_ALGOS,
    RunConfig,
    TrainConfig,
    attribute_docs,
    config_fields,
    config_from_values,
    config_values,
)
from dcur_ros.curriculum import Curriculum
from dcur_ros.errors import DcurError
from dcur_ros.run import LearnCohort, LearnRun, TeachRun

STRING, INTEGER, DOUBLE, BOOL = "string", "integer", "double", "bool"
STRING_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY = "string_array", "integer_array", "double_array"


@dataclass(frozen=True)
class NodeParameter:
    """One declared ROS parameter: name, type, default (None: declared without a value), description."""

    name: str
    type: str
    default: Any
    description: str
    flag: str = ""
    """The `dcur node` option that fills it (default: --name with dashes)."""
    field: str = ""
    """The run field it carries to the node (`run_field`), in every run class that has it; empty: the
    node's own setting."""

    @property
    def option(self) -> str:
        return self.flag or "--" + self.name.replace("_", "-").replace(".", "-")


@dataclass(frozen=True)
class NodeKind:
    """A node of dcur-ros: what it does and what configures it."""

    name: str
    summary: str
    parameters: tuple[NodeParameter, ...]
    hyperparameters: bool = False
    """Also configured by train.* and <algo>.* (teacher, student)."""

    @property
    def module(self) -> str:
        return f"dcur_nodes.{self.name}"

    def all_parameters(self, algo: str | None = None) -> list[NodeParameter]:
        params = list(self.parameters)
        if self.hyperparameters:
            params += hyperparameter_parameters(algo or "td3")
        return params


_FIELD_TYPES = {str: STRING, Path: STRING, Curriculum: STRING, bool: BOOL, int: INTEGER, float: DOUBLE,
                dict: STRING}
"""A run field's type as a ROS parameter's; a dict field travels as a JSON object's text."""


def _field_type(run_class: type, field_name: str) -> type:
    hint = typing.get_type_hints(run_class)[field_name]
    return typing.get_origin(hint) or hint


def run_field(run_class: type, field_name: str, description: str = "", flag: str = "",
              name: str = "") -> NodeParameter:
    """The parameter (`name`, default `field_name`) that carries a field of `run_class` to a node.

    Its type and default are the field's (a required field's default is empty: the node says so),
    and so is its description unless `description` gives another: the field's docstring.
    """
    item = next(f for f in dataclasses.fields(run_class) if f.name == field_name)
    kind = _FIELD_TYPES[_field_type(run_class, field_name)]
    default = item.default if item.default is not dataclasses.MISSING else ""
    description = description or attribute_docs(run_class).get(field_name, "")
    return NodeParameter(name or field_name, kind, default, description, flag, field_name)


def _carried(kind: NodeKind, run_class: type) -> list[NodeParameter]:
    names = {item.name for item in dataclasses.fields(run_class)}
    return [p for p in kind.parameters if p.field in names]


COHORT_MEMBER_PARAMETERS = ("curriculum", "out", "labels")
"""What a cohort's member has of its own, besides its seed: the rest are the student node's parameters."""


def cohort_member_entry(member: LearnRun) -> dict[str, Any]:
    """Member `member`'s entry in the student node's `cohort` parameter."""
    values = run_parameters(STUDENT, member)
    return {"seed": member.seed, **{name: values[name] for name in COHORT_MEMBER_PARAMETERS}}


def run_parameters(kind: NodeKind, run: TeachRun | LearnRun | LearnCohort) -> dict[str, Any]:
    """{parameter: value} of every field of `run` that `kind`'s parameters carry (paths resolved,
    a curriculum as its spec): the launcher's half of `run_arguments`."""
    values = {}
    for param in _carried(kind, type(run)):
        value = getattr(run, param.field)
        values[param.name] = (str(value.resolve()) if isinstance(value, Path)
                              else value.spec if isinstance(value, Curriculum)
                              else json.dumps(value, sort_keys=True) if isinstance(value, dict) else value)
    return values


def run_arguments(kind: NodeKind, run_class: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """{field: value} of `run_class` that `kind`'s parameter `values` carry, typed as the fields are:
    the node's half of `run_parameters`."""
    arguments = {}
    for param in _carried(kind, run_class):
        hint, value = _field_type(run_class, param.field), values[param.name]
        if hint is Curriculum:
            arguments[param.field] = Curriculum.parse(str(value))
        elif hint is dict:
            arguments[param.field] = _json_object(param.name, value)
        else:
            arguments[param.field] = hint(value)
    return arguments


def _json_object(name: str, text: Any) -> dict[str, Any]:
    if isinstance(text, dict):  # a cohort entry's, already parsed
        return text
    if not str(text or "").strip():
        return {}
    try:
        value = json.loads(str(text))
    except ValueError:
        value = None
    if not isinstance(value, dict):
        raise DcurError(f"parameter {name} must be a JSON object, got {text!r}")
    return value


INTRUDERS = NodeParameter(
    "intruders", STRING, "fail", "what a request or reply without the run's token does "
    "(dcur_nodes.transport.exchange): fail (the node stops with an error naming the service) "
    "or warn (refused, logged)")
"""Every node's `intruders` parameter."""
RUN_TOKEN = NodeParameter(
    "run_token", STRING, "", "the run's token, drawn by the launcher for each run: every request and reply "
    "between the run's nodes carries it, and one without it is refused (empty: a node on its own)")
"""Every node's `run_token` parameter, given on its command line (`--print-nodes` shows it)."""

SIMULATOR = NodeKind("simulator", "a gymnasium environment answering sim/reset and sim/step; publishes "
                     "every training transition on `transitions`", (
    NodeParameter("env_id", STRING, "Hopper-v5", "gymnasium environment id", "--env"),
    NodeParameter("seed", INTEGER, 0,
                  "seed of the training env; the test env (sim/eval/*) uses seed + 10000"),
    NodeParameter("max_episode_steps", INTEGER, 0, "episode step limit; 0 keeps the environment's own"),
    NodeParameter("clip_actions", BOOL, False, "clip out-of-bounds actions instead of refusing them"),
    NodeParameter("restore", STRING, "", "resume: restore both environments from this state file of a "
                  "teacher's or student's checkpoint (empty: start fresh)"),
    NodeParameter("prepare_acting", BOOL, False, "import torch at start-up, not with the first sim/act "
                  "request that acts with a policy (a teacher's simulator)"),
    NodeParameter("robot", STRING, "", "a robot spec (TOML, dcur_ros.robot): step that robot on its standard "
                  "topics (JointState or Float64MultiArray observations, Float64MultiArray actions, a "
                  "std_srvs reset) instead of the gymnasium env_id; test episodes on its test_namespace"),
    INTRUDERS,
    RUN_TOKEN,
))
LOGGER = NodeKind("logger", "records what the run's producer hands it on logger/record losslessly to an "
                  "MCAP bag; checks index continuity", (
    NodeParameter("out", STRING, "", "bag directory to create (required)"),
    NodeParameter("provenance", STRING, "{}", "JSON object added to the bag's custom metadata"),
    NodeParameter("overwrite", BOOL, False, "replace an existing bag directory"),
    NodeParameter("describe_timeout", DOUBLE, 60.0,
                  "seconds to wait for sim/describe to fill the environment's provenance (0: do not ask); "
                  "a simulator started beside the logger may take many seconds to come up"),
    NodeParameter("append", BOOL, False, "continue the existing closed bag at out (a resumed run)"),
    NodeParameter("compression", STRING, "none", "MCAP chunk compression: none or zstd"),
    NodeParameter("max_bag_size", INTEGER, 0, "split the bag into files of at most this many bytes "
                  "(0: one file)"),
    NodeParameter("total", INTEGER, 0, "transitions the producer will record in all (a teacher's epochs x "
                  "steps_per_epoch), told to followers on logger/fetch: their curricula's N (0: unknown, "
                  "then no one can follow)"),
    INTRUDERS,
    RUN_TOKEN,
))
EVALUATION = run_field(
    TeachRun, "evaluation", "when the test episodes run: inline (at the end of each epoch), "
    "concurrent (on a thread beside the next epoch's training; same results) or auto (concurrent when "
    "this process may use 2 cores)")
"""The teacher's and the student's `evaluation` parameter (`dcur_ros.evaluation.scheduler`)."""
PREPARED = NodeParameter(
    "prepared", BOOL, False, "the launcher has prepared the run directory: write the run files into it "
    "(overwrite then only records what was asked)")
"""The teacher's and the student's `prepared` parameter, set by `dcur teach` and `dcur learn`."""
TEST_ENV = NodeParameter(
    "test_env", STRING, "local", "where the test episodes run: local (a copy of the simulator's test "
    "environment in this process, built from sim/describe) or simulator (sim/eval/* round trips, e.g. for a "
    "robot's driver)")
"""The teacher's and the student's `test_env` parameter, where test episodes run (when: `evaluation`;
`dcur_nodes.transport.clients.make_test_env`)."""

TEACHER = NodeKind("teacher", "the TD3/SAC online loop, stepping the simulator; publishes `evaluations`", (
    NodeParameter("algo", STRING, "td3", f"teacher algorithm: {TEACH_ALGOS}"),
    run_field(TeachRun, "env_id", "the environment the simulator must have (empty: any)", "--env"),
    run_field(TeachRun, "out", "run directory for config.json, progress.csv, test_returns.csv and "
                  "policy.pt (required)"),
    run_field(TeachRun, "overwrite", "replace the run files in an existing run directory"),
    PREPARED,
    NodeParameter("wait_for_logger", BOOL, False, "record through the logger's logger/record service and "
                  "finish once it has recorded everything"),
    NodeParameter("logger_window", INTEGER, 1024, "transitions per logger/record request (with "
                  "wait_for_logger); the teacher is at most two requests ahead of the bag"),
    NodeParameter("logger_timeout", DOUBLE, 300.0, "fail when the logger answers nothing for this "
                  "many seconds while the teacher waits for it (0: wait for ever)"),
    run_field(TeachRun, "resume", "continue from the last checkpoint in out (the simulator must be "
              "restored from it too)"),
    run_field(TeachRun, "checkpoint_every", "checkpoint to out/checkpoint every this many epochs and "
              "after the last (0: never)"),
    run_field(TeachRun, "step_by_step", "one sim/step call per step, for a driver without sim/act (false: "
              "hand the simulator the steps between two updates in one sim/act call, acting there with a "
              "copy of the policy); the same transitions"),
    TEST_ENV,
    EVALUATION,
    run_field(TeachRun, "compression", "the bag's chunk compression, recorded in config.json "
              "(the logger applies it)"),
    run_field(TeachRun, "max_bag_size", "the bag's split size, recorded in config.json (the logger "
              "applies it)"),
    run_field(TeachRun, "tensorboard"),
    INTRUDERS,
    RUN_TOKEN,
), hyperparameters=True)
PLAYER = NodeKind("player", "replays a teacher bag, or a running teacher's recording, to the student that "
                  "asks on player/fetch, gated by the curriculum", (
    NodeParameter("bag", STRING, "", "teacher bag directory (required unless follow is given)"),
    run_field(LearnRun, "follow", "a running teacher's namespace: play what its logger has recorded so far "
              "(logger/fetch there) instead of a bag; the curriculum must not look ahead"),
    run_field(LearnRun, "follow_timeout", "seconds a live player waits for its teacher to record more "
              "before it gives up (0: forever)"),
    NodeParameter("curriculum", STRING, "all", "data curriculum: add:f=50K, add:p=800K,f=0, scale:c=1.1 "
                  "or all; a cohort's curricula joined by ';' are released by their union"),
    NodeParameter("start_step", INTEGER, TrainConfig.update_after,
                  "student clock at the first refresh step (update_after)"),
    NodeParameter("refresh_every", INTEGER, TrainConfig.update_every,
                  "the window is refreshed every this many student steps (update_every)"),
    NodeParameter("chunk_size", INTEGER, 20_000, "transitions per player/fetch reply, at most"),
    INTRUDERS,
    RUN_TOKEN,
))
STUDENT = NodeKind("student", "the student loop, fed by the player; X% online steps and test episodes on "
                   "its own simulator", (
    NodeParameter("algo", STRING, "td3", f"student algorithm: {LEARN_ALGOS}"),
    run_field(LearnRun, "curriculum", "the curriculum the player must play (required)"),
    run_field(LearnRun, "online_percent", "X% online: one exploring env step every round(100/X) updates"),
    run_field(LearnRun, "env_id", "the environment the simulator must have (empty: any; a cohort "
                  "keeps it as given, so that its checkpoint is the launcher's cohort's)", "--env"),
    run_field(LearnRun, "out", "run directory for config.json, progress.csv, test_returns.csv and "
              "policy.pt (required)"),
    run_field(LearnRun, "overwrite", "replace the run files in an existing run directory"),
    PREPARED,
    run_field(LearnRun, "bag", "the bag the player plays, recorded in config.json "
                  "(empty: the one the player announces)"),
    run_field(LearnRun, "follow", "the running teacher the player follows (recorded in config.json; "
              "the player's own parameter decides)"),
    run_field(LearnRun, "follow_timeout"),
    run_field(LearnRun, "tensorboard"),
    run_field(LearnRun, "checkpoint_every", "checkpoint to out/checkpoint every this many epochs and "
              "after the last (0: never)"),
    run_field(LearnRun, "resume", "continue from the last checkpoint in out (the simulator must be "
              "restored from it too)"),
    run_field(LearnRun, "labels", "labels recorded at the top level of config.json, as a JSON object "
              '(a sweep\'s: {"sweep": {...}}; empty: none)'),
    EVALUATION,
    TEST_ENV,
    run_field(LearnCohort, "device", "where the networks live: cpu, cuda or auto (cuda when a GPU is "
                  "visible)"),
    NodeParameter("cohort", STRING, "", "a cohort in this one node: a JSON list of its members, "
                  '[{"curriculum": "all", "seed": 90, "out": "runs/c/all_s90"}, ...], each may add its '
                  "labels (empty: one student; then out is the cohort's directory, curriculum the members' "
                  "joined by ';', the other parameters are every member's, and member i tests and steps "
                  "online on the simulator in namespace m<i> below this node's)"),
    INTRUDERS,
    RUN_TOKEN,
), hyperparameters=True)

POLICY = NodeKind("policy", "runs an exported policy (ONNX or TorchScript) or a policy.pt: an action on "
                  "`action` for every observation on `observation` (std_msgs/Float64MultiArray)", (
    NodeParameter("policy", STRING, "", "an exported .onnx or TorchScript file (dcur export), a policy.pt or "
                  "a run directory holding one (required)"),
    NodeParameter("backend", STRING, "auto", "onnx (onnxruntime; never imports torch), torch, or auto: onnx "
                  "for a .onnx file, else torch"),
    NodeParameter("observation_topic", STRING, "observation", "topic of the observations (relative names "
                  "resolve in the node's namespace)"),
    NodeParameter("action_topic", STRING, "action", "topic the actions are published on"),
    NodeParameter("message_type", STRING, "std_msgs/Float64MultiArray", "type of both topics: "
                  "std_msgs/Float64MultiArray or std_msgs/Float32MultiArray"),
    NodeParameter("action_low", DOUBLE_ARRAY, None, "lower bounds the actions are clipped to, one per "
                  "action component (unset: the policy's own bounds)"),
    NodeParameter("action_high", DOUBLE_ARRAY, None, "upper bounds the actions are clipped to (unset: the "
                  "policy's own bounds)"),
    NodeParameter("reliability", STRING, "reliable", "QoS reliability of both topics: reliable or "
                  "best_effort (as many sensor drivers publish)"),
    NodeParameter("depth", INTEGER, 10, "QoS history depth (keep last) of both topics"),
    NodeParameter("threads", INTEGER, 1, "intra-op threads of onnxruntime or torch"),
    NodeParameter("robot", STRING, "", "a robot spec (TOML, dcur_ros.robot) whose topics the policy runs on: "
                  "its observation (sensor_msgs/JointState or std_msgs/Float64MultiArray) and action topics "
                  "in its namespace, and its action bounds; it replaces observation_topic, action_topic and "
                  "message_type"),
))
NODES: dict[str, NodeKind] = {kind.name: kind
                              for kind in (SIMULATOR, LOGGER, TEACHER, PLAYER, STUDENT, POLICY)}


def node_kind(name: str) -> NodeKind:
    try:
        return NODES[name]
    except KeyError:
        raise DcurError(f"unknown node {name!r}; the nodes are {', '.join(NODES)}") from None


# --------------------------------------------------------------------------- hyperparameters


def _parameter_type(hint: Any) -> tuple[str, bool]:
    """(ROS parameter type, optional) of a config field's type hint."""
    optional = False
    args = typing.get_args(hint)
    if type(None) in args:
        optional = True
        hint = next(a for a in args if a is not type(None))
    if typing.get_origin(hint) is tuple:
        item = typing.get_args(hint)[0]
        return {int: INTEGER_ARRAY, float: DOUBLE_ARRAY, str: STRING_ARRAY}[item], optional
    return {int: INTEGER, float: DOUBLE, bool: BOOL, str: STRING}[hint], optional


def _parameter_name(key: str, algo: str) -> str:
    section, _, name = key.partition(".")
    return f"{algo}.{name}" if section == "algo" else key


def hyperparameter_parameters(algo: str) -> list[NodeParameter]:
    """train.* and <algo>.* parameters of a teacher or student with algorithm `algo`."""
    params = []
    for item in config_fields(algo):
        kind, _ = _parameter_type(item.hint)
        default = list(item.default) if isinstance(item.default, tuple) else item.default
        params.append(NodeParameter(_parameter_name(item.key, algo), kind, default, item.doc))
    return params


def hyperparameter_values(cfg: RunConfig) -> dict[str, Any]:
    """{parameter name: value} of every hyperparameter of `cfg` (None for unset optionals)."""
    return {_parameter_name(key, cfg.algo_name): value for key, value in config_values(cfg).items()}


def config_from_parameters(algo: str, values: Mapping[str, Any]) -> RunConfig:
    """The validated RunConfig that the train.* and <algo>.* parameter `values` describe.

    Parameters not given keep their defaults; values are typed as ROS parameters are.
    """
    keys = {_parameter_name(item.key, algo): item.key for item in config_fields(algo)}
    return config_from_values(algo, {keys[name]: value for name, value in values.items() if name in keys})


# --------------------------------------------------------------------------- files and command lines


def _nested(values: Mapping[str, Any]) -> dict[str, Any]:
    tree: dict[str, Any] = {}
    for name, value in values.items():
        if value is None:
            continue  # declared without a value
        *sections, leaf = name.split(".")
        node = tree
        for section in sections:
            node = node.setdefault(section, {})
        node[leaf] = value
    return tree


def check_parameter_names(name: str, values: Mapping[str, Any]) -> None:
    """DcurError unless node `name` declares every parameter in `values` (its own and its algorithm's)."""
    declared = {p.name for p in node_kind(name).parameters}
    if "algo" in values:
        declared |= {p.name for p in hyperparameter_parameters(str(values["algo"]))}
    unknown = sorted(set(values) - declared)
    if unknown:
        raise DcurError(f"node {name} has no parameter {', '.join(unknown)}")


def write_parameters_file(path: Path, nodes: Mapping[str, Mapping[str, Any]]) -> Path:
    """A ROS 2 parameters YAML: one `/**/<node>` section per node name in `nodes`, every name checked."""
    for name, values in nodes.items():
        check_parameter_names(name, values)
    document = {f"/**/{name}": {"ros__parameters": _nested(values)} for name, values in nodes.items()}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def node_command(name: str, namespace: str, parameters_file: Path | None = None,
                 ros_args: Sequence[str] = (), intruders: str = INTRUDERS.default,
                 token: str = "") -> list[str]:
    """The command line that starts node `name` in `namespace` with this interpreter.

    The run's `token` and an `intruders` policy other than the default are given as `-p NAME:=...`
    on the command line, not in the parameters file, so that `--print-nodes` shows them.
    """
    node_kind(name)
    argv = [sys.executable, "-m", f"dcur_nodes.{name}", "--ros-args", "-r", f"__ns:={namespace}"]
    if parameters_file is not None:
        argv += ["--params-file", str(parameters_file)]
    if token:
        argv += parameter_argument(RUN_TOKEN.name, token)
    if intruders != INTRUDERS.default:
        argv += parameter_argument(INTRUDERS.name, intruders)
    return [*argv, *ros_args]


def parameter_argument(name: str, value: Any) -> list[str]:
    """`-p name:=value` with the value written as YAML, as rcl parses it."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1 << 30).strip()
    if text.endswith("\n..."):
        text = text[: -len("\n...")]
    elif text.endswith("..."):
        text = text[:-3].strip()
    return ["-p", f"{name}:={text}"]


def parameter_arguments(values: Mapping[str, Any]) -> list[str]:
    argv: list[str] = []
    for name, value in values.items():
        if value is not None:
            argv += parameter_argument(name, value)
    return argv


def describe_parameters(params: Iterable[NodeParameter]) -> str:
    """A terminal table of parameters: name, type, default, description."""
    rows = [(p.name, p.type, "(unset)" if p.default is None else repr(p.default), p.description)
            for p in params]
    width = max((len(r[0]) for r in rows), default=0)
    lines = []
    for name, kind, default, description in rows:
        lines.append(f"  {name:<{width}}  {kind}, default {default}")
        lines.append(f"  {'':<{width}}  {description}")
    return "\n".join(lines)
