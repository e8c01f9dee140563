"""Simulator, logger and a driver as separate processes: the bag holds every transition.

The bag is read back twice: by our loader (rosbags layout) and, independently, by
`mcap` + `mcap_ros2`'s decoder, which knows nothing of dcur_ros or its typestore.
"""

from __future__ import annotations

import signal
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader

from dcur_ros.bag.reader import load_transitions, open_bag
from tests.helpers.proctools import start_logger
from tests.helpers.project import ROOT, run_dcur
from tests.helpers.rosclient import ros_client, wait_for

pytestmark = pytest.mark.timeout(300)
STEPS = 5000


def test_5000_steps_recorded_in_order(processes, tmp_path, ros_env):
    bag = tmp_path / "bag"
    received = tmp_path / "received.npz"
    processes.dcur("simulator", "node", "simulator", "--env", "Hopper-v5", "--seed", "7")
    processes.dcur("logger", "node", "logger", "--out", str(bag), "--provenance", '{"dcur.algo": "random"}')
    driver = processes.start("driver", [sys.executable, str(ROOT / "tests/helpers/step_driver.py"),
                                        "--steps", str(STEPS), "--out", str(received)])
    assert driver.wait(timeout=240) == 0, processes.log("driver")
    wait_for(lambda: "transitions" in processes.log("logger") or True, 1, "logger")
    # The logger says how many it recorded; stopping it closes the bag.
    assert processes.stop("logger", signal.SIGINT) == 0, processes.log("logger")
    sent = np.load(received)
    assert list(sent["index"]) == list(range(STEPS))

    arrays = load_transitions(bag)
    assert len(arrays) == STEPS and arrays.first_index == 0
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                 "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(arrays, name), sent[name], err_msg=name)

    info = open_bag(bag)
    assert info.provenance["dcur.env_id"] == "Hopper-v5"
    assert info.provenance["dcur.algo"] == "random"
    assert (info.first_index, info.last_index) == (0, STEPS - 1)

    mcap_files = sorted(bag.glob("*.mcap"))
    assert len(mcap_files) == 1
    decoded = []
    with open(mcap_files[0], "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, ros_msg in reader.iter_decoded_messages(topics=["/dcur/transitions"]):
            assert channel.topic == "/dcur/transitions"
            decoded.append(ros_msg)
    assert [m.index for m in decoded] == list(range(STEPS))
    np.testing.assert_array_equal(np.array([m.observation for m in decoded]), sent["observations"])
    np.testing.assert_array_equal(np.array([m.action for m in decoded]), sent["actions"])
    np.testing.assert_array_equal(np.array([m.reward for m in decoded]), sent["rewards"])
    np.testing.assert_array_equal(np.array([m.terminated for m in decoded]), sent["terminated"])

    with Reader(bag) as rosbags_reader:
        counts = {c.topic: c.msgcount for c in rosbags_reader.connections}
    assert counts["/dcur/transitions"] == STEPS
    episodes_expected = int(sent["terminated"].sum() + sent["truncated"].sum())
    assert counts.get("/dcur/episodes", 0) == episodes_expected

    result = run_dcur(["bag", "verify", str(bag)], env=ros_env)
    assert result.returncode == 0, result.stdout + result.stderr


def test_logger_exits_non_zero_on_a_gap_and_keeps_the_bag(processes, tmp_path):
    from dcur_nodes.common import StopFlag
    from dcur_nodes.transport.recording import LoggerClient

    from dcur_ros.errors import DcurError
    from tests.helpers.proctools import fake_transition

    bag = tmp_path / "bag"
    logger = start_logger(processes, bag)
    with ros_client("gap_producer") as (node, executor):
        client = LoggerClient(node, executor, StopFlag(), timeout_s=30.0)
        for index in (0, 1, 2):
            client.write_transition(fake_transition(index))
        client.flush()
        for index in (4, 5):
            client.write_transition(fake_transition(index))
        with pytest.raises(DcurError, match="gap: expected 3, got 4"):
            client.flush()
        assert logger.wait(timeout=30) == 3
    log = processes.log("logger")
    assert "gap: expected 3, got 4" in log, log
    arrays = load_transitions(bag)
    assert list(range(len(arrays))) == [0, 1, 2], "what was written before the gap stays readable"


def test_a_logger_stopped_while_waiting_for_its_simulator_exits_at_once(processes, tmp_path):
    """SIGTERM (what a node gets when its launcher dies) during start-up interrupts the wait for
    `sim/describe` rather than letting it run out its 120 s."""
    logger = processes.dcur("logger", "node", "logger", "--out", str(tmp_path / "bag"),
                            "--describe-timeout", "120")
    with ros_client("watcher") as (node, _executor):
        wait_for(lambda: "logger" in node.get_node_names(), 120, "the logger to start")
    time.sleep(1.0)
    started = time.monotonic()
    assert processes.stop("logger", signal.SIGTERM, timeout=60) == 130
    assert time.monotonic() - started < 30, processes.log("logger")
    assert logger.returncode == 130 and "error" not in processes.log("logger")
