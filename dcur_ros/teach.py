"""The teacher: SpinningUp's online off-policy loop, recording its whole history.

Every transition the teacher sees goes to the sink (a bag writer in-process, or
nothing when the ROS logger records the simulator's topic), so the teacher data of
DCUR is exactly the teacher's logged environment interaction, in order.

A run can be checkpointed every K epochs and resumed (`TeacherState`): at an epoch
boundary the loop's whole state is its agent (networks and optimizers, saved by the
caller, with its torch streams), the replay buffer, the numpy Generator, the counters, and the
two environments' `EnvState` (resets so far, the current episode's actions; see
`dcur_ros.envstate`). A loop started from that state continues exactly as the
uninterrupted one would.

The test episodes of epoch k run on an `Evaluator` (`dcur_ros.evaluation.scheduler`) with the
policy snapshot of the end of epoch k: inline, or on a thread beside epoch k+1's
training. Either way epoch k's effects (the sink's evaluation, the record, `on_epoch`,
then its checkpoint) happen once its evaluation is done, in epoch order, from the
loop's thread, and all of them before the loop returns or raises. A checkpoint of
epoch k holds the loop's state at the end of epoch k (the agent's state from the
snapshot, a view of the first rows of the buffer) and the test environment after
evaluation k; with concurrent evaluation it is written during epoch k+1, when
evaluation k is done, so a run killed meanwhile resumes from epoch k-1's checkpoint.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dcur_ros.acting import act_segment, segment_from
from dcur_ros.algos.agent import one_member
from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.buffers import ReplayBuffer
from dcur_ros.config import TrainConfig
from dcur_ros.envstate import CountingEnv, EnvState
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import NOT_APPLICABLE, EpochRecord, epoch_record, mean_or_nan
from dcur_ros.evaluation.scheduler import Evaluated, Evaluator, test_episodes
from dcur_ros.transitions import EnvPort, EnvSpec, EpisodeResult, EvaluationResult, TransitionSink

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

OnEpoch = Callable[[EpochRecord, EvaluationResult], None]
"""Called after every epoch with its log row and its test episodes."""


@dataclass
class TeacherState:
    """The teacher loop after `epoch` epochs: everything but the agent needed to continue exactly."""

    epoch: int
    buffer: ReplayBuffer
    rng_state: dict[str, Any]
    torch_rng_state: torch.Tensor
    observation: np.ndarray
    ep_ret: float
    ep_len: int
    episodes: int
    """Training episodes finished so far (and written to the sink)."""
    gradient_steps: int
    elapsed_s: float
    train_env: EnvState
    test_env: EnvState | None
    """The test environment after this epoch's evaluation (filled in when that is done)."""
    extra: dict[str, Any] = field(default_factory=dict)
    agent_state: dict[str, Any] | None = None
    """The agent's state dict at this epoch (None: the caller's agent as it is); not stored as loop state."""

    @property
    def env_steps(self) -> int:
        return self.train_env.next_index


Checkpoint = Callable[[TeacherState], None]
"""Called every `checkpoint_every` epochs (after the epoch's `on_epoch`) with the loop's state."""


def seed_run(train_cfg: TrainConfig) -> np.random.Generator:
    """Seed torch and set its numerics (`dcur_ros.algos.numerics`); the returned Generator is the
    loop's only numpy randomness."""
    torch.manual_seed(train_cfg.seed)
    use_run_numerics(train_cfg.torch_threads)
    return np.random.default_rng(train_cfg.seed)


def check_spec(agent: Agent, spec: EnvSpec, what: str) -> None:
    if (agent.spec.observation_dim, agent.spec.action_dim) != (spec.observation_dim, spec.action_dim):
        raise DcurError(
            f"{what} {spec.env_id} has obs_dim={spec.observation_dim}, act_dim={spec.action_dim}, "
            f"but the agent was built for obs_dim={agent.spec.observation_dim}, "
            f"act_dim={agent.spec.action_dim}"
        )


def run_teacher(
    agent: Agent,
    train_cfg: TrainConfig,
    env: EnvPort,
    test_env: EnvPort,
    sink: TransitionSink | None = None,
    on_epoch: OnEpoch | None = None,
    checkpoint: Checkpoint | None = None,
    checkpoint_every: int = 1,
    resume: TeacherState | None = None,
    evaluation: str = "inline",
) -> list[EpochRecord]:
    """Train `agent` online for epochs * steps_per_epoch environment steps.

    SpinningUp's loop: uniform random actions for the first `start_steps` steps,
    then `agent.act` with exploration; from step `update_after` on, every
    `update_every` steps do `update_every` updates on minibatches from the agent's
    own replay buffer (which holds every step); after every epoch, test the
    deterministic policy. Every transition, finished episode and evaluation goes to
    `sink`. Returns one `EpochRecord` per epoch (of this call: after `resume`, the
    epochs after its own).

    Every `checkpoint_every` epochs (0: never) and after the last, `checkpoint` gets
    the loop's `TeacherState`. With `resume` (such a state, the agent already loaded
    and both environments restored to its `train_env` and `test_env`) the loop goes on
    from there. `evaluation` (inline, concurrent or auto) says where the test episodes
    run (see the module docstring); the results are the same.
    """
    train_cfg.validate()
    if agent.members != 1:
        raise DcurError(f"a teacher is an agent of one member, not {agent.members}")
    check_spec(agent, env.spec, "environment")
    check_spec(agent, test_env.spec, "test environment")
    rng = seed_run(train_cfg)
    spec = env.spec
    total_steps = train_cfg.epochs * train_cfg.steps_per_epoch
    env = CountingEnv(env, track_episode=True)
    test_env = CountingEnv(test_env)

    records: list[EpochRecord] = []
    train_returns: list[float] = []

    def finish_epoch(done: Evaluated) -> None:
        """Epoch k's effects, once its evaluation is done: sink, record, on_epoch, checkpoint."""
        epoch_stats, train_return_mean, state = done.context
        if sink is not None:
            sink.write_evaluation(done.result)
        record = epoch_record(done.result, epoch_stats, (NOT_APPLICABLE, NOT_APPLICABLE), NOT_APPLICABLE,
                              train_return_mean)
        records.append(record)
        if on_epoch is not None:
            on_epoch(record, done.result)
        if state is not None:
            state.test_env = done.test_env
            checkpoint(state)

    if resume is None:
        buffer = ReplayBuffer(spec.observation_dim, spec.action_dim, total_steps)
        start_time = time.monotonic()
        gradient_steps, episodes, first_step = 0, 0, 0
        obs = env.reset()
        ep_ret, ep_len = 0.0, 0
    else:
        buffer = resume.buffer
        rng.bit_generator.state = resume.rng_state
        torch.set_rng_state(resume.torch_rng_state)
        start_time = time.monotonic() - resume.elapsed_s
        gradient_steps, episodes = resume.gradient_steps, resume.episodes
        first_step = resume.epoch * train_cfg.steps_per_epoch
        if resume.env_steps != first_step or buffer.size != first_step:
            raise DcurError(f"checkpoint of epoch {resume.epoch} holds {resume.env_steps} steps and "
                            f"{buffer.size} buffered transitions, not {first_step}")
        env.continue_from(resume.train_env)
        test_env.continue_from(resume.test_env)
        obs = np.asarray(resume.observation, dtype=np.float64)
        ep_ret, ep_len = resume.ep_ret, resume.ep_len
    # Closing the evaluator waits for the evaluations still running: no record is lost.
    with Evaluator(test_env, evaluation, finish_epoch) as evaluator:
        t = first_step
        while t < total_steps:
            # The steps up to the next update or epoch end, with one policy (dcur_ros.acting).
            segment = segment_from(t, train_cfg, total_steps, ep_len)
            acted = act_segment(env, segment, obs, agent, rng)
            for transition, episode_length in zip(acted.transitions, acted.episode_lengths, strict=True):
                if sink is not None:
                    sink.write_transition(transition)
                ep_ret += transition.reward
                ep_len += 1
                buffer.add(transition.observation, transition.action, transition.reward,
                           transition.next_observation, transition.terminated)
                if episode_length == 0:  # the segment has reset the env after this step
                    train_returns.append(ep_ret)
                    episodes += 1
                    if sink is not None:
                        sink.write_episode(EpisodeResult(
                            episode=transition.episode,
                            episode_return=ep_ret,
                            length=ep_len,
                            first_index=transition.index - ep_len + 1,
                            end_index=transition.index + 1,
                            terminated=transition.terminated,
                            truncated=not transition.terminated,
                            wall_time=time.monotonic() - start_time,
                        ))
                    ep_ret, ep_len = 0.0, 0
            obs = acted.observation
            t = segment.end - 1

            if t >= train_cfg.update_after and t % train_cfg.update_every == 0:
                for j in range(train_cfg.update_every):
                    # SpinningUp passes the block-local j as TD3's policy-delay timer.
                    agent.update(one_member(buffer.sample(agent.batch_size, rng)), j)
                gradient_steps += train_cfg.update_every

            if (t + 1) % train_cfg.steps_per_epoch == 0:
                epoch = (t + 1) // train_cfg.steps_per_epoch
                policy, agent_state = evaluator.snapshot(agent, epoch)
                state = None
                if checkpoint is not None and checkpoint_every > 0 and (
                        epoch % checkpoint_every == 0 or epoch == train_cfg.epochs):
                    # copy.copy(buffer): its first rows, which never change (the buffer only appends).
                    state = TeacherState(
                        epoch=epoch, buffer=copy.copy(buffer), rng_state=rng.bit_generator.state,
                        torch_rng_state=torch.get_rng_state(), observation=np.array(obs, dtype=np.float64),
                        ep_ret=ep_ret, ep_len=ep_len, episodes=episodes, gradient_steps=gradient_steps,
                        elapsed_s=time.monotonic() - start_time, train_env=env.state(obs), test_env=None,
                        agent_state=agent_state)
                job = test_episodes(train_cfg.num_test_episodes, train_cfg.max_ep_len, epoch=epoch,
                                    env_steps=t + 1, gradient_steps=gradient_steps, start_time=start_time)
                epoch_stats = agent.stats.take()[0]
                evaluator.submit(epoch, policy, job, (epoch_stats, mean_or_nan(train_returns), state))
                train_returns = []
            evaluator.deliver()
            t += 1
    return records
