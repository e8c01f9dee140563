"""A robot on standard ROS 2 messages: its spec, and its environment against the stand-in, step for step."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dcur_ros.robot import RobotSpecError, call_reward, load_robot_spec, robot_spec_from_dict
from dcur_ros.sim import Simulator
from tests.helpers.project import ROOT

STAND_IN = ROOT / "examples" / "standard_robot.py"

REACHER = """
name = "reacher"
namespace = "/robot1"
observation_dim = 10
action_low = [-1.0, -1.0]
action_high = [1.0, 1.0]
reward_topic = "reward"
done_topic = "done"
max_episode_steps = 50
timeout = 20.0
"""


def _spec(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "robot.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("text", "message"), [
    ('name = "r"\naction_low = [-1]\naction_high = [1]\nmax_episode_steps = 5\nobservation_dim = 2\n',
     "give either reward_function, or both reward_topic and done_topic"),
    (REACHER.replace("observation_dim = 10", 'observation_type = "sensor_msgs/JointState"'),
     "a JointState observation needs joints"),
    (REACHER + 'colour = "red"\n', "unknown keys ['colour']"),
    (REACHER.replace("[1.0, 1.0]", "[1.0]"), "action_low and action_high need the same"),
    (REACHER.replace("max_episode_steps = 50", "max_episode_steps = 50.5"),
     "max_episode_steps must be an integer"),
    ("name = [", "does not parse"),
])
def test_a_bad_spec_is_one_line(tmp_path: Path, text: str, message: str) -> None:
    with pytest.raises(RobotSpecError, match="robot spec") as caught:
        load_robot_spec(_spec(tmp_path, text))
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_a_reward_function_is_imported_and_checked(tmp_path: Path) -> None:
    module = tmp_path / "rewards.py"
    module.write_text("def reach(o, a, o2):\n    return -float(abs(o2).sum()), bool(o2[0] > 10)\n"
                      "def broken(o, a, o2):\n    return float('nan'), False\n")
    spec = robot_spec_from_dict({"name": "r", "observation_dim": 2, "action_low": [-1], "action_high": [1],
                                 "max_episode_steps": 5, "reward_function": f"{module}:reach"})
    assert spec.env_spec().env_id == "robot:r"
    reward, terminated = call_reward(spec.reward(), np.zeros(2), np.zeros(1), np.array([11.0, -1.0]))
    assert reward == -12.0 and terminated is True
    broken = robot_spec_from_dict({"name": "r", "observation_dim": 2, "action_low": [-1], "action_high": [1],
                                   "max_episode_steps": 5, "reward_function": f"{module}:broken"})
    with pytest.raises(RobotSpecError, match="not finite"):
        call_reward(broken.reward(), np.zeros(2), np.zeros(1), np.zeros(2))
    with pytest.raises(RobotSpecError, match="has no function nothing"):
        robot_spec_from_dict({"name": "r", "observation_dim": 2, "action_low": [-1], "action_high": [1],
                              "max_episode_steps": 5, "reward_function": f"{module}:nothing"}).reward()


def _rollout(processes, tmp_path: Path, spec: Path, actions: np.ndarray, seed: int = 0
             ) -> subprocess.CompletedProcess:
    np.save(tmp_path / "actions.npy", actions)
    return subprocess.run([sys.executable, "-m", "tests.helpers.robot_rollout", str(spec),
                           str(tmp_path / "actions.npy"), str(tmp_path / "seen.npz"), "--seed", str(seed)],
                          env=processes.env, cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("rate", ["", "control_rate = 10.0\n"], ids=["matched", "fixed rate"])
def test_the_robot_env_steps_exactly_as_the_env_behind_the_stand_in(processes, tmp_path: Path,
                                                                     rate: str) -> None:
    """Each step takes the first observation after its action, or (at a fixed control rate, the stand-in
    answering well within the period) the latest one at the end of the period: the same transitions."""
    processes.start("robot", [sys.executable, str(STAND_IN), "--env", "Reacher-v5", "--seed", "3",
                              "--ros-args", "-r", "__ns:=/robot1"])
    actions = np.random.default_rng(0).uniform(-1.2, 1.2, size=(120, 2))
    done = _rollout(processes, tmp_path, _spec(tmp_path, REACHER + rate), actions)
    assert done.returncode == 0, done.stderr[-3000:]
    seen = np.load(tmp_path / "seen.npz")

    local = Simulator("Reacher-v5", 3, clip_actions=True)
    local.reset()
    expected = []
    for action in actions:
        t = local.step(action)
        expected.append(t)
        if t.done:
            local.reset()
    np.testing.assert_array_equal(seen["obs"], [t.observation for t in expected])
    np.testing.assert_array_equal(seen["obs2"], [t.next_observation for t in expected])
    np.testing.assert_array_equal(seen["rew"], [t.reward for t in expected])
    np.testing.assert_array_equal(seen["truncated"], [t.truncated for t in expected])
    assert seen["truncated"].sum() == 2 and not seen["terminated"].any(), "two episodes cut at 50 steps"
    np.testing.assert_array_equal(seen["index"], np.arange(120))


def test_joint_states_in_the_declared_order_and_a_reward_function(processes, tmp_path: Path) -> None:
    processes.start("robot", [sys.executable, str(STAND_IN), "--env", "Reacher-v5", "--seed", "4",
                              "--joint-states", "--ros-args", "-r", "__ns:=/arm"])
    (tmp_path / "arm_rewards.py").write_text(
        "def effort(o, a, o2):\n    return -float((a ** 2).sum()), False\n")
    spec = _spec(tmp_path, f"""
name = "arm"
namespace = "/arm"
observation = "joint_states"
observation_type = "sensor_msgs/JointState"
joints = ["joint1", "joint0"]
action_low = [-1.0, -1.0]
action_high = [1.0, 1.0]
reward_function = "{tmp_path / 'arm_rewards.py'}:effort"
max_episode_steps = 50
timeout = 20.0
""")
    actions = np.random.default_rng(1).uniform(-1, 1, size=(30, 2))
    done = _rollout(processes, tmp_path, spec, actions)
    assert done.returncode == 0, done.stderr[-3000:]
    seen = np.load(tmp_path / "seen.npz")

    import gymnasium

    env = gymnasium.make("Reacher-v5")
    env.reset(seed=4)
    data = env.unwrapped.data

    def joints() -> np.ndarray:  # joint1 before joint0, positions then velocities
        return np.array([data.qpos[1], data.qpos[0], data.qvel[1], data.qvel[0]])

    first = joints()
    after = []
    for action in actions:
        env.step(action)
        after.append(joints())
    np.testing.assert_array_equal(seen["obs"][0], first)
    np.testing.assert_array_equal(seen["obs2"], after)
    np.testing.assert_allclose(seen["rew"], -(actions ** 2).sum(axis=1), rtol=0, atol=0)


def test_a_silent_robot_is_a_one_line_error_naming_what_went_silent(processes, tmp_path: Path) -> None:
    spec = _spec(tmp_path, REACHER.replace("timeout = 20.0", "timeout = 2.0"))
    done = _rollout(processes, tmp_path, spec, np.zeros((3, 2)))
    assert done.returncode == 1 and "Traceback" not in done.stderr
    assert "robot reacher: no reset service /robot1/reset after 2 s" in done.stderr.strip().splitlines()[-1]


def test_a_policy_runs_on_the_robot_it_names_and_acts_as_in_its_own_test_episode(processes, tmp_path: Path
                                                                                  ) -> None:
    from std_msgs.msg import Float64
    from std_srvs.srv import Trigger

    from dcur_ros.cli import main as dcur
    from dcur_ros.results.runlog import read_test_returns
    from dcur_ros.sim import EVAL_SEED_OFFSET
    from tests.helpers.rosclient import call, ros_client, spin_for, wait_for

    run = tmp_path / "reacher_td3"
    assert dcur(["teach", "--in-process", "--env", "Reacher-v5", "--algo", "td3", "--seed", "0",
                 "--out", str(run), "--epochs", "1", "--steps-per-epoch", "300", "--no-tensorboard",
                 *(f"--set={s}" for s in ("update_after=100", "start_steps=100", "num_test_episodes=1",
                                           "hidden_sizes=16,16"))]) == 0
    processes.start("robot", [sys.executable, str(STAND_IN), "--env", "Reacher-v5",
                              "--seed", str(EVAL_SEED_OFFSET), "--ros-args", "-r", "__ns:=/robot1"])
    processes.dcur("policy", "node", "policy", "--policy", str(run), "--robot", str(_spec(tmp_path, REACHER)))
    rewards: list[float] = []
    with ros_client("deploy_test") as (node, executor):
        node.create_subscription(Float64, "/robot1/reward", lambda m: rewards.append(m.data), 100)
        wait_for(lambda: node.count_publishers("/robot1/action") > 0
                 and node.count_subscribers("/robot1/observation") > 0, 60, "the policy node's topics")
        spin_for(executor, 1.0)
        answer = call(node, executor, node.create_client(Trigger, "/robot1/reset"), Trigger.Request())
        assert answer.success

        def episode_over() -> bool:
            executor.spin_once(timeout_sec=0.05)
            return len(rewards) >= 50

        wait_for(episode_over, 60, "50 steps of the stand-in")
        spin_for(executor, 0.5)
    _, returns, lengths = read_test_returns(run)
    assert len(rewards) == 50 == lengths[0], "the stand-in stops at its time limit"
    assert sum(rewards) == returns[0], "the policy acts on the robot as in the run's own test episode"


def test_a_teacher_on_the_stand_in_records_what_the_same_teacher_records_in_process(processes, ros_env,
                                                                                     tmp_path: Path) -> None:
    """`dcur teach --robot`: the simulator node steps the robot's topics; bag and progress.csv equal
    the teacher's on the env behind the stand-in, in-process (its test episodes on a second stand-in)."""
    from dcur_ros.bag.reader import load_transitions, read_provenance
    from dcur_ros.results.runlog import read_progress
    from dcur_ros.sim import EVAL_SEED_OFFSET
    from tests.helpers.csvtools import without_wall_time

    seed = 5
    processes.start("robot", [sys.executable, str(STAND_IN), "--env", "Reacher-v5", "--seed", str(seed),
                              "--ros-args", "-r", "__ns:=/robot1"])
    processes.start("robot_test", [sys.executable, str(STAND_IN), "--env", "Reacher-v5", "--seed",
                                   str(seed + EVAL_SEED_OFFSET), "--ros-args", "-r", "__ns:=/robot1_test"])
    spec = _spec(tmp_path, REACHER + 'test_namespace = "/robot1_test"\n')
    common = ["--algo", "td3", "--seed", str(seed), "--epochs", "2", "--steps-per-epoch", "200",
              "--no-tensorboard", *(f"--set={s}" for s in ("update_after=100", "start_steps=150",
                                                          "num_test_episodes=2", "hidden_sizes=16,16"))]
    robot = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "teach", "--robot", str(spec), *common,
                            "--out", str(tmp_path / "robot")], env=ros_env, cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
    assert robot.returncode == 0, robot.stdout[-2000:] + robot.stderr[-2000:]
    local = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "teach", "--in-process", "--env",
                            "Reacher-v5", *common, "--out", str(tmp_path / "local")], env=ros_env, cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert local.returncode == 0, local.stderr[-2000:]

    on_robot = load_transitions(tmp_path / "robot" / "bag")
    in_process = load_transitions(tmp_path / "local" / "bag")
    assert len(on_robot) == len(in_process) == 400
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations", "terminated",
                 "truncated"):
        np.testing.assert_array_equal(getattr(on_robot, name), getattr(in_process, name), err_msg=name)
    assert without_wall_time(read_progress(tmp_path / "robot")) == without_wall_time(
        read_progress(tmp_path / "local"))
    assert read_provenance(tmp_path / "robot" / "bag")["dcur.env_id"] == "robot:reacher"

    # A student learns from the robot's bag (its test episodes in the env behind the stand-in) and exports.
    student = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "learn", "--in-process", "--bag",
                              str(tmp_path / "robot"), "--env", "Reacher-v5", "--curriculum", "scale:c=1.1",
                              "--algo", "td3", "--seed", "90", "--epochs", "1", "--steps-per-epoch", "200",
                              "--no-tensorboard", "--set=update_after=100", "--set=hidden_sizes=16,16",
                              "--set=num_test_episodes=1", "--out", str(tmp_path / "student")],
                             env=ros_env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert student.returncode == 0, student.stderr[-2000:]
    exported = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "export", str(tmp_path / "student"),
                               "--format", "onnx", "--out", str(tmp_path / "student.onnx")], env=ros_env,
                              cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert exported.returncode == 0, exported.stderr[-2000:]
    assert (tmp_path / "student.onnx").stat().st_size > 0


def test_teach_on_a_robot_refuses_what_cannot_work_in_one_line(tmp_path: Path) -> None:
    spec = _spec(tmp_path, REACHER)
    cases = [(["--in-process"], "--robot runs over ROS"),
             (["--env", "Hopper-v5"], "name two environments"),
             (["--evaluation", "concurrent"], "evaluation must be inline")]
    for extra, message in cases:
        done = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "teach", "--robot", str(spec),
                               "--epochs", "1", "--seed", "0", "--out", str(tmp_path / "out"), *extra],
                              cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert done.returncode != 0 and message in done.stderr and "Traceback" not in done.stderr, done.stderr
    shown = subprocess.run([sys.executable, "-m", "dcur_ros.cli", "node", "simulator", "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert shown.returncode == 0 and "--robot ROBOT" in shown.stdout and "a robot spec" in shown.stdout
