"""Concurrent evaluation (dcur_ros.evaluation.scheduler) gives exactly the results of inline evaluation.

Tiny in-process runs (Pendulum-v1, 16x16 networks, 300 steps per epoch, 3 epochs) are
run twice, inline and concurrent, and compared on everything but wall times: the
loop's records, progress.csv and test_returns.csv, the bag (transitions, episodes,
evaluations) and the final policy. A resume with concurrent evaluation equals the
uninterrupted run, and a run that fails mid-epoch still writes the record of the
evaluation that was in flight.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from dcur_ros.bag import load_teacher_bag
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.scheduler import Evaluator, resolve_evaluation_mode
from dcur_ros.launch.inprocess import learn_in_process, teach_in_process
from dcur_ros.results.policy_file import POLICY_FILE
from dcur_ros.results.runlog import read_progress, read_test_returns
from dcur_ros.run import LearnRun, TeachRun
from dcur_ros.sim import make_envs
from tests.helpers.csvtools import without_wall_time

pytestmark = pytest.mark.timeout(300)

TINY = ["hidden_sizes=16,16", "start_steps=200", "update_after=100", "num_test_episodes=2"]
EPOCHS = 3


def teacher(out: Path, algo: str, evaluation: str, **changes) -> TeachRun:
    run = TeachRun.create(env_id="Pendulum-v1", out=out, epochs=EPOCHS, seed=5, algo=algo,
                          steps_per_epoch=300, overrides=TINY, ros=False, tensorboard=False,
                          evaluation=evaluation)
    return run.replace(**changes) if changes else run


def student(out: Path, bag: Path, algo: str, evaluation: str, online: float = 10.0) -> LearnRun:
    overrides = ["update_after=100", "num_test_episodes=2"] + (
        ["actor_hidden_sizes=16,16", "critic_hidden_sizes=16,16", "vae_hidden_sizes=16,16",
         "n_act_samples=10", "batch_size=32"] if algo == "bcq" else ["hidden_sizes=16,16"])
    return LearnRun.create(bag=bag, curriculum="scale:c=1.0", out=out, epochs=EPOCHS, seed=7, algo=algo,
                           online_percent=online, steps_per_epoch=300, overrides=overrides, ros=False,
                           tensorboard=False, evaluation=evaluation)


def same_run_files(a: Path, b: Path) -> None:
    rows = without_wall_time(read_progress(a))
    assert rows == without_wall_time(read_progress(b))
    assert [int(row["epoch"]) for row in rows] == list(range(1, EPOCHS + 1))
    for x, y in zip(read_test_returns(a), read_test_returns(b), strict=True):
        np.testing.assert_array_equal(x, y)
    policy_a = torch.load(a / POLICY_FILE, weights_only=False)
    policy_b = torch.load(b / POLICY_FILE, weights_only=False)
    for key, tensor in policy_a["state_dict"]["parts"]["actor"].items():
        torch.testing.assert_close(tensor, policy_b["state_dict"]["parts"]["actor"][key], rtol=0, atol=0)


def same_bag(a: Path, b: Path) -> None:
    x, y = load_teacher_bag(a / "bag"), load_teacher_bag(b / "bag")
    for name in ("observations", "actions", "rewards", "next_observations", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(x.arrays, name), getattr(y.arrays, name), err_msg=name)
    assert [(e.episode, e.episode_return, e.length) for e in x.episodes] == \
        [(e.episode, e.episode_return, e.length) for e in y.episodes]

    def evaluations(bag):
        return [(e.epoch, e.env_steps, e.gradient_steps, e.episode_returns, e.episode_lengths)
                for e in bag.evaluations]

    assert evaluations(x) == evaluations(y)
    assert [e.epoch for e in y.evaluations] == list(range(1, EPOCHS + 1))


@pytest.fixture(scope="module")
def teachers(tmp_path_factory) -> dict[tuple[str, str], Path]:
    root = tmp_path_factory.mktemp("teachers")
    outs = {}
    for algo in ("td3", "sac"):
        for evaluation in ("inline", "concurrent"):
            out = root / f"{algo}_{evaluation}"
            teach_in_process(teacher(out, algo, evaluation), show_progress=False)
            outs[algo, evaluation] = out
    return outs


@pytest.mark.parametrize("algo", ["td3", "sac"])
def test_concurrent_teacher_equals_inline(teachers, algo) -> None:
    same_run_files(teachers[algo, "inline"], teachers[algo, "concurrent"])
    same_bag(teachers[algo, "inline"], teachers[algo, "concurrent"])


@pytest.mark.parametrize("algo", ["bcq", "td3"])
def test_concurrent_student_equals_inline(teachers, tmp_path, algo) -> None:
    bag = teachers["td3", "inline"]
    for evaluation in ("inline", "concurrent"):
        learn_in_process(student(tmp_path / evaluation, bag, algo, evaluation), show_progress=False)
    same_run_files(tmp_path / "inline", tmp_path / "concurrent")


def test_bcq_evaluation_draws_from_its_own_stream(teachers, tmp_path) -> None:
    # The test latents are reseeded per epoch: epochs' test episodes do not share one stream,
    # and the agent's own latent stream (online exploration) is never advanced by testing.
    from dcur_ros.algos import make_agent
    from dcur_ros.evaluation.scheduler import policy_snapshot

    env, _ = make_envs("Pendulum-v1", 0, 200)
    agent = make_agent("bcq", env.spec, None, [3])
    before = agent.act_generators[0].get_state()
    first, state = policy_snapshot(agent, epoch=1)
    second, _ = policy_snapshot(agent, epoch=2)
    obs = np.zeros((1, env.spec.observation_dim))
    first.act(obs, True, [None])
    assert torch.equal(agent.act_generators[0].get_state(), before)
    own = state["streams"]["act_generators"][0]
    assert torch.equal(own, before), "the checkpoint keeps the agent's own stream"
    assert not torch.equal(first.act_generators[0].get_state(), second.act_generators[0].get_state())
    env.close()


def test_resume_with_concurrent_evaluation_equals_the_uninterrupted_run(teachers, tmp_path) -> None:
    """Stop a concurrent teacher after epoch 2's checkpoint (an on_epoch that raises), then resume."""
    from dcur_ros.launch import inprocess

    reference = teachers["td3", "inline"]
    out = tmp_path / "teacher"
    run = teacher(out, "td3", "concurrent")
    original = inprocess.progress_bar

    class Stop(Exception):
        pass

    def stopping_bar(*args, **kwargs):
        bar = original(*args, **kwargs)
        update = bar.__enter__()

        def on_epoch(record):
            update(record)
            if record.epoch == 2:
                raise Stop

        class Bar:
            def __enter__(self):
                return on_epoch

            def __exit__(self, *exc):
                return bar.__exit__(*exc)

        return Bar()

    inprocess.progress_bar = stopping_bar
    try:
        with pytest.raises(Stop):
            teach_in_process(run, show_progress=False)
    finally:
        inprocess.progress_bar = original
    # on_epoch of epoch 2 raised before its checkpoint: the checkpoint is epoch 1's.
    assert len(read_progress(out)) == 2
    teach_in_process(run.replace(resume=True), show_progress=False)
    same_run_files(reference, out)
    same_bag(reference, out)


class SlowEnv:
    """A test environment whose steps take a while, so an evaluation is in flight when training fails."""

    def __init__(self, env, delay_s: float) -> None:
        self.env, self.delay_s, self.spec = env, delay_s, env.spec

    def reset(self):
        return self.env.reset()

    def step(self, action):
        time.sleep(self.delay_s)
        return self.env.step(action)


class FailingEnv:
    """A training environment that fails at step `fail_at`."""

    def __init__(self, env, fail_at: int) -> None:
        self.env, self.fail_at, self.spec, self.steps = env, fail_at, env.spec, 0

    def reset(self):
        return self.env.reset()

    def step(self, action):
        self.steps += 1
        if self.steps == self.fail_at:
            raise RuntimeError("the robot stopped")
        return self.env.step(action)


def test_a_run_stopped_mid_evaluation_loses_nothing(tmp_path) -> None:
    from dcur_ros.algos import make_agent
    from dcur_ros.teach import run_teacher

    run = teacher(tmp_path / "t", "td3", "concurrent")
    train = dataclasses.replace(run.config.train, max_ep_len=50)
    env, test_env = make_envs("Pendulum-v1", 5, 50)
    agent = make_agent("td3", env.spec, run.config.algo, [5])
    seen, written, threads = [], [], []

    class Sink:
        def write_transition(self, transition):
            pass

        def write_episode(self, episode):
            pass

        def write_evaluation(self, evaluation):
            written.append(evaluation.epoch)

    def on_epoch(record, evaluation):
        seen.append(record.epoch)
        threads.append(threading.current_thread() is threading.main_thread())

    # Epoch 1's evaluation (100 slow test steps) is still running when step 310 fails.
    with pytest.raises(RuntimeError, match="the robot stopped"):
        run_teacher(agent, train, FailingEnv(env, 310), SlowEnv(test_env, 0.01), sink=Sink(),
                    on_epoch=on_epoch, evaluation="concurrent")
    assert seen == written == [1], "the evaluation in flight was finished and recorded"
    assert all(threads), "records are emitted from the loop's thread"
    # A run that ends while its last evaluation runs: run_teacher returns only after it.
    env2, test_env2 = make_envs("Pendulum-v1", 5, 50)
    records = run_teacher(make_agent("td3", env2.spec, run.config.algo, [5]), train, env2,
                          SlowEnv(test_env2, 0.002), evaluation="concurrent")
    assert [r.epoch for r in records] == [1, 2, 3] and not math.isnan(records[-1].test_return_mean)
    for e in (env, test_env, env2, test_env2):
        e.close()


def test_evaluator_delivers_in_order_and_raises_a_jobs_error() -> None:
    delivered = []

    class Env:
        spec = None

        def state(self):
            return None

    def job(delay):
        def run(policy, test_env):
            time.sleep(delay)
            return delay
        return run

    def deliver(done):
        delivered.append((done.epoch, done.result))

    with Evaluator(Env(), "concurrent", deliver) as evaluator:
        for epoch, delay in enumerate((0.05, 0.0, 0.01), start=1):
            evaluator.submit(epoch, None, job(delay))
    assert delivered == [(1, 0.05), (2, 0.0), (3, 0.01)]

    def broken(policy, test_env):
        raise ValueError("broken test env")

    with pytest.raises(ValueError, match="broken test env"), \
            Evaluator(Env(), "concurrent", delivered.append) as evaluator:
        evaluator.submit(1, None, broken)


def test_modes_and_bad_input(tmp_path) -> None:
    assert resolve_evaluation_mode("auto", cores=1) == "inline"
    assert resolve_evaluation_mode("auto", cores=2) == "concurrent"
    assert resolve_evaluation_mode("inline", cores=8) == "inline"
    with pytest.raises(DcurError, match="evaluation is one of inline, concurrent, auto"):
        teacher(tmp_path / "x", "td3", "parallel")
    run = teacher(tmp_path / "y", "td3", "auto")
    assert TeachRun.from_dict(run.to_dict()).evaluation == "auto"
    with pytest.raises(DcurError, match="overlap"):
        LearnRun.create(bag=tmp_path, curriculum="all", out=tmp_path / "s", epochs=1, seed=0,
                        overrides=["overlap_states=100"], ros=False, evaluation="concurrent")
