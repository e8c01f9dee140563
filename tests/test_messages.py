"""Tests of dcur_ros.messages: definitions, CDR codecs against rclpy and the hand-written reference,
and the conversions on both rclpy and rosbags message objects."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from dcur_interfaces.msg import EpisodeResult as EpisodeResultMsg
from dcur_interfaces.msg import EvaluationResult as EvaluationResultMsg
from dcur_interfaces.msg import Transition as TransitionMsg
from dcur_interfaces.msg import TransitionBatch
from dcur_interfaces.srv import StepEnv
from rclpy.serialization import deserialize_message, serialize_message

from dcur_ros import messages
from dcur_ros.errors import BagError, ContinuityError
from dcur_ros.messages import (
    EPISODE_TYPE,
    TRANSITION_BATCH_TYPE,
    TRANSITION_TYPE,
    decode_batch,
    decode_episode,
    decode_evaluation,
    decode_transition,
    decode_transitions,
    encode_batch,
    encode_episode,
    encode_evaluation,
    encode_transition,
    episode_from_message,
    evaluation_from_message,
    fill_episode,
    fill_evaluation,
    fill_transition,
    get_typestore,
    new_message,
    transition_from_message,
)
from dcur_ros.messages import reference as cdr_reference
from dcur_ros.transitions import (
    EnvSpec,
    EpisodeResult,
    EvaluationResult,
    Transition,
    TransitionArrays,
    random_arrays,
)

ROOT = Path(__file__).resolve().parents[1]
SHAPES = [(0, 11, 3), (1, 11, 3), (5, 3, 1), (7, 2, 2), (64, 17, 6), (20_000, 11, 3)]


def random_transition(index: int = 7, obs_dim: int = 11, act_dim: int = 3, seed: int = 0) -> Transition:
    rng = np.random.default_rng(seed)
    return Transition(
        index=index, episode=2, step=5, observation=rng.standard_normal(obs_dim),
        action=rng.uniform(-1, 1, act_dim), reward=float(rng.standard_normal()),
        next_observation=rng.standard_normal(obs_dim), terminated=False, truncated=True,
    )


def assert_transitions_equal(a: Transition, b: Transition) -> None:
    assert (a.index, a.episode, a.step, a.reward, a.terminated, a.truncated) == (
        b.index, b.episode, b.step, b.reward, b.terminated, b.truncated)
    for name in ("observation", "action", "next_observation"):
        x, y = getattr(a, name), getattr(b, name)
        assert isinstance(x, np.ndarray) and x.dtype == np.float64, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def assert_arrays_equal(a: TransitionArrays, b: TransitionArrays) -> None:
    assert a.first_index == b.first_index and len(a) == len(b)
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                 "terminated", "truncated"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)


def equal_but_padding(mine: bytes, rclpy_bytes: bytes, padding: np.ndarray) -> bool:
    """rclpy leaves alignment padding uninitialised and may append spare bytes."""
    assert len(mine) <= len(rclpy_bytes) <= len(mine) + 16
    ours, theirs = np.frombuffer(mine, np.uint8), np.frombuffer(rclpy_bytes, np.uint8)[: len(mine)]
    return bool(np.array_equal(ours[~padding], theirs[~padding]))


def batch_padding(count: int, obs_dim: int, act_dim: int) -> np.ndarray:
    offsets, size = cdr_reference.batch_layout(count, obs_dim, act_dim)
    meaningful = np.zeros(4 + size, dtype=bool)
    meaningful[: 4 + 20] = True
    per_row = (1, 1, obs_dim, act_dim, 1, obs_dim, 1, 1)
    itemsize = (4, 4, 8, 8, 8, 8, 1, 1)
    for (length_at, data_at), width, item in zip(offsets, per_row, itemsize, strict=True):
        meaningful[4 + length_at : 4 + length_at + 4] = True
        meaningful[4 + data_at : 4 + data_at + count * width * item] = True
    return ~meaningful


def transition_padding(obs_dim: int, act_dim: int) -> np.ndarray:
    padding = np.zeros(messages.transition_payload_size(obs_dim, act_dim), dtype=bool)
    o, a = obs_dim, act_dim
    for start in (20, 28 + 8 * o, 44 + 8 * o + 8 * a):  # payload offsets of the 4-byte gaps
        padding[4 + start : 4 + start + 4] = True
    return padding


# --------------------------------------------------------------------------- definitions


def test_definitions_are_the_interface_package() -> None:
    shipped = messages.interfaces_dir()
    canonical = ROOT / "msg_defs" / "dcur_interfaces"
    assert shipped.resolve() == canonical.resolve()  # a checkout: the symlink, one copy
    for sub, pattern in (("msg", "*.msg"), ("srv", "*.srv")):
        names = sorted(p.name for p in (canonical / sub).glob(pattern))
        assert names and names == sorted(p.name for p in (shipped / sub).glob(pattern))
    assert "dcur_interfaces/msg/PlayerInfo" in messages.message_names()
    assert "float64[] next_observation" in messages.message_definition(TRANSITION_TYPE)


def test_typestore_has_every_message_and_is_cached() -> None:
    store = get_typestore()
    assert store is get_typestore()
    for name in messages.message_names():
        assert name in store.types, name
    assert "std_msgs/msg/UInt64" in store.types  # the Jazzy store underneath


def test_library_does_not_import_rclpy() -> None:
    code = ("import sys, dcur_ros.messages, dcur_ros.bag; "
            "sys.exit(1 if any(m == 'rclpy' or m.startswith('rclpy.') for m in sys.modules) else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=ROOT).returncode == 0


# --------------------------------------------------------------------------- Transition


@pytest.mark.parametrize(("obs_dim", "act_dim"), [(11, 3), (1, 1), (17, 6)])
def test_transition_bytes_match_reference_and_rclpy(obs_dim: int, act_dim: int) -> None:
    t = random_transition(obs_dim=obs_dim, act_dim=act_dim)
    mine = encode_transition(t)
    assert mine == cdr_reference.encode_transition(t)
    reference = serialize_message(fill_transition(TransitionMsg(), t))
    assert equal_but_padding(mine, reference, transition_padding(obs_dim, act_dim))
    assert_transitions_equal(transition_from_message(deserialize_message(mine, TransitionMsg)), t)
    assert_transitions_equal(decode_transition(reference), t)
    assert_transitions_equal(decode_transition(mine), t)


def test_bulk_decode_equals_typestore_per_message() -> None:
    transitions = [random_transition(index=i, seed=i) for i in range(50)]
    data = [encode_transition(t) for t in transitions]
    data[3] = data[3] + b"\x00\x00"  # trailing CDR padding as rmw may deliver it
    bulk = decode_transitions(data)
    one_by_one = TransitionArrays.from_transitions([decode_transition(d) for d in data])
    assert_arrays_equal(bulk, one_by_one)
    index, _ = messages.decode_transitions_with_index(data)
    assert index.tolist() == list(range(50))


def test_transition_decode_errors_are_bag_errors() -> None:
    data = encode_transition(random_transition())
    with pytest.raises(BagError, match="cannot decode"):
        decode_transition(data[:40])
    with pytest.raises(BagError, match="dimensions changed"):
        decode_transitions([data, encode_transition(random_transition(obs_dim=4))])
    with pytest.raises(BagError, match="not a little-endian CDR"):
        messages.peek_transition(b"\x00\x00" + data[2:])


# --------------------------------------------------------------------------- episodes, evaluations


def test_episode_round_trips_through_rclpy() -> None:
    e = EpisodeResult(episode=3, episode_return=-12.5, length=1000, first_index=3000, end_index=4000,
                      terminated=False, truncated=True, wall_time=81.25)
    assert episode_from_message(deserialize_message(encode_episode(e), EpisodeResultMsg)) == e
    assert decode_episode(serialize_message(fill_episode(EpisodeResultMsg(), e))) == e
    assert decode_episode(encode_episode(e)) == e


def test_evaluation_round_trips_and_fills_statistics() -> None:
    ev = EvaluationResult(epoch=2, env_steps=8000, gradient_steps=7000, episode_returns=(1.5, 2.5, 5.0),
                          episode_lengths=(10, 12, 1000), wall_time=3.5)
    back = deserialize_message(encode_evaluation(ev), EvaluationResultMsg)
    assert evaluation_from_message(back) == ev
    assert back.mean_return == pytest.approx(3.0) and back.max_return == 5.0 and back.min_return == 1.5
    assert back.mean_length == pytest.approx(340.6666, rel=1e-4)
    assert decode_evaluation(serialize_message(fill_evaluation(EvaluationResultMsg(), ev))) == ev
    empty = EvaluationResult(epoch=0, env_steps=0, gradient_steps=0, episode_returns=(), episode_lengths=(),
                             wall_time=0.0)
    msg = deserialize_message(encode_evaluation(empty), EvaluationResultMsg)
    assert math.isnan(msg.mean_return) and math.isnan(msg.mean_length) and list(msg.episode_returns) == []
    assert decode_evaluation(encode_evaluation(empty)) == empty


def test_episode_decode_error_is_one_line() -> None:
    with pytest.raises(BagError, match=EPISODE_TYPE) as info:
        decode_episode(b"\x00\x01\x00\x00\x01")
    assert "\n" not in str(info.value)


# --------------------------------------------------------------------------- TransitionBatch


@pytest.mark.parametrize(("count", "obs_dim", "act_dim"), SHAPES)
def test_batch_bytes_match_reference_and_rclpy(count: int, obs_dim: int, act_dim: int) -> None:
    arrays = random_arrays(count + 3, obs_dim, act_dim, first_index=40, seed=count)
    mine = encode_batch(arrays, 3, count + 3)
    assert mine == cdr_reference.encode_batch(arrays, 3, count + 3)
    rows = slice(3, None)
    msg = TransitionBatch(
        first_index=43, count=count, observation_dim=obs_dim, action_dim=act_dim,
        episode=arrays.episode[rows], step=arrays.step[rows], observations=arrays.observations[rows].ravel(),
        actions=arrays.actions[rows].ravel(), rewards=arrays.rewards[rows],
        next_observations=arrays.next_observations[rows].ravel(),
        terminated=arrays.terminated[rows].tolist(), truncated=arrays.truncated[rows].tolist(),
    )
    reference = serialize_message(msg)
    assert equal_but_padding(mine, reference, batch_padding(count, obs_dim, act_dim))
    back = deserialize_message(mine, TransitionBatch)
    header = (back.first_index, back.count, back.observation_dim, back.action_dim)
    assert header == (43, count, obs_dim, act_dim)
    np.testing.assert_array_equal(back.next_observations, arrays.next_observations[rows].ravel())

    expected = arrays.take(np.arange(3, count + 3), first_index=43)
    for data in (mine, reference, memoryview(mine)):  # rclpy's buffer may carry spare bytes
        assert_arrays_equal(decode_batch(data), expected)
    assert_arrays_equal(cdr_reference.decode_batch(mine), expected)


def test_batch_is_a_rosbags_message_too() -> None:
    arrays = random_arrays(10, 11, 3)
    msg = get_typestore().deserialize_cdr(encode_batch(arrays, 2, 9), TRANSITION_BATCH_TYPE)
    assert msg.first_index == 2 and msg.count == 7 and msg.observations.shape == (77,)


def test_batch_decode_rejects_malformed_data_in_one_line() -> None:
    arrays = random_arrays(10, 11, 3)
    data = encode_batch(arrays, 0, 10)
    for bad, pattern in (
        (data[:-5], "truncated"),
        (data[:30], "truncated"),
        (data[:10], "not little-endian CDR"),
        (b"\x00\x00" + data[2:], "not little-endian CDR"),
        # count says 11 rows, the sequences hold 10
        (data[:12] + (11).to_bytes(4, "little") + data[16:], "expected 11"),
        # observation_dim says 12: observations has 110 values, not 120
        (data[:16] + (12).to_bytes(4, "little") + data[20:], "observations has 110 values, expected 120"),
    ):
        with pytest.raises(ContinuityError, match=pattern) as info:
            decode_batch(bad)
        assert "\n" not in str(info.value)


def test_encode_batch_rejects_rows_outside_the_arrays() -> None:
    with pytest.raises(ValueError, match="rows"):
        encode_batch(random_arrays(5, 3, 1), 2, 6)


# --------------------------------------------------------------------------- conversions


def test_fill_transition_on_rclpy_rosbags_and_a_response_field() -> None:
    t = random_transition()
    rclpy_msg = fill_transition(TransitionMsg(), t)
    assert_transitions_equal(transition_from_message(rclpy_msg), t)

    response = StepEnv.Response()
    assert fill_transition(response.transition, t) is response.transition
    assert_transitions_equal(transition_from_message(response.transition), t)

    rosbags_msg = new_message(TRANSITION_TYPE, index=0, episode=0, step=0, observation=np.zeros(0),
                              action=np.zeros(0), reward=0.0, next_observation=np.zeros(0),
                              terminated=False, truncated=False)
    fill_transition(rosbags_msg, t)
    assert messages.serialize(rosbags_msg, TRANSITION_TYPE) == encode_transition(t)
    assert_transitions_equal(transition_from_message(rosbags_msg), t)


def test_fill_works_when_rclpy_checks_fields() -> None:
    """With ROS_PYTHON_CHECK_FIELDS=1 rclpy refuses numpy arrays; the fill falls back to array.array."""
    t = random_transition()
    msg = fill_transition(TransitionMsg(check_fields=True), t)
    assert_transitions_equal(transition_from_message(msg), t)
    ev = EvaluationResult(epoch=1, env_steps=2, gradient_steps=3, episode_returns=(1.0, 2.0),
                          episode_lengths=(4, 5), wall_time=0.5)
    assert evaluation_from_message(fill_evaluation(EvaluationResultMsg(check_fields=True), ev)) == ev
    e = EpisodeResult(episode=np.uint32(1), episode_return=np.float64(2.0), length=np.int64(3),
                      first_index=np.uint64(0), end_index=np.uint64(3), terminated=np.bool_(True),
                      truncated=np.bool_(False), wall_time=1.0)
    back = episode_from_message(fill_episode(EpisodeResultMsg(check_fields=True), e))
    assert back == EpisodeResult(1, 2.0, 3, 0, 3, True, False, 1.0)
    assert type(back.episode) is int and type(back.terminated) is bool


def test_transition_from_message_copies_float64() -> None:
    obs = np.arange(4, dtype=np.float32)
    msg = new_message(TRANSITION_TYPE, index=1, episode=0, step=1, observation=obs.astype(np.float64),
                      action=np.ones(2), reward=1.0, next_observation=np.zeros(4), terminated=False,
                      truncated=False)
    t = transition_from_message(msg)
    msg.observation[0] = 99.0
    assert t.observation[0] == 0.0 and t.observation.dtype == np.float64
    fill_transition(msg, Transition(1, 0, 1, obs, np.ones(2, np.float32), 1.0, obs, False, False))
    assert msg.observation.dtype == np.float64 and msg.action.dtype == np.float64



def test_the_sequence_number_of_each_stream_is_its_messages_first_field() -> None:
    episode = EpisodeResult(episode=3, episode_return=1.0, length=10, first_index=30, end_index=40,
                            terminated=True, truncated=False, wall_time=1.0)
    evaluation = EvaluationResult(epoch=9, env_steps=1, gradient_steps=1, episode_returns=(1.0,),
                                  episode_lengths=(1,), wall_time=1.0)
    big = random_transition(index=2**40 + 5)
    assert messages.sequence_number(messages.TRANSITION_TYPE, encode_transition(big)) == 2**40 + 5
    assert messages.sequence_number(messages.EPISODE_TYPE, encode_episode(episode)) == 3
    assert messages.sequence_number(messages.EVALUATION_TYPE, messages.encode_evaluation(evaluation)) == 9
    with pytest.raises(BagError, match="not little-endian CDR"):
        messages.sequence_number(messages.EPISODE_TYPE, b"\x01\x00\x00\x00" + bytes(8))


def test_an_environment_spec_round_trips_through_the_describe_response() -> None:
    from dcur_interfaces.srv import DescribeEnv

    spec = EnvSpec(env_id="Hopper-v5", observation_dim=11, action_dim=3, action_low=(-1.0, -1.0, -0.5),
                   action_high=(1.0, 1.0, 0.5), max_episode_steps=1000)
    response = messages.fill_env_spec(DescribeEnv.Response(), spec)
    assert messages.env_spec_from_message(deserialize_message(serialize_message(response),
                                                              DescribeEnv.Response)) == spec
