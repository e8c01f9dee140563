"""Acting between two updates: the teacher's steps with one policy, taken in one call.

SpinningUp's loop (`dcur_ros.teach`) interleaves acting and learning:

    for t = 0, 1, ..., T - 1:
        a_t = uniform(low, high)                     if t < start_steps
              clip(mu(s_t) + eps, low, high)         otherwise, eps ~ N(0, act_noise^2)
                                                     (SAC: a_t ~ pi(. | s_t), squashed)
        s_{t+1}, r_t, d_t = env.step(a_t); reset when d_t or the episode reached max_ep_len
        if t >= update_after and t % update_every == 0:   update_every gradient steps
        if (t + 1) % steps_per_epoch == 0:               the end of an epoch: test the policy

Between two of these *decision points* nothing changes the policy, so the steps in
between, a **segment** (`Segment`: from one step after a decision point up to and
including the next one), depend only on the actor's parameters, the loop's random
streams (its numpy Generator; for SAC, the agent's torch generator too), the observation to act on
and how long the episode in progress has lasted. `take_steps` takes a segment's steps:

* in-process, on the environment itself, step by step as SpinningUp's loop does;
* over ROS, inside the simulator node (service `sim/act`, `SegmentServer`): the request
  carries the actor's parameters (`actor_parameters`) and the streams' states
  (`generator_state`), and the response the segment's transitions and the streams' new
  states, which the loop takes over (`set_generator_state`).

It is the same function in both places, drawing the same numbers in the same order from
the same states with the same weights, so the transitions are the same bit for bit. What
changes is the cost: one round trip per segment (update_every = 50 steps with SpinningUp's
defaults) instead of one per step, and the acting runs on the simulator's core.

`act_segment(env, ...)` is what a loop calls: an environment that can take a whole segment
itself (`SegmentPort`, as the simulator node's client can) does; any other is stepped here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from dcur_ros.config import TEACH_ALGOS, TrainConfig, algorithm, to_dict
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvPort, Transition

if TYPE_CHECKING:
    from dcur_ros.algos import Agent

MAX_SEGMENT_STEPS = 256
"""The most steps one `sim/act` request takes (the client splits longer segments): it bounds
the response's size and the time the simulator is busy with one request."""


@dataclass(frozen=True)
class Segment:
    """The steps t = first_step .. first_step + steps - 1 of the teacher's loop, all with one policy."""

    first_step: int
    steps: int
    start_steps: int
    """Steps t < start_steps act uniformly at random, the others with the policy."""
    episode_length: int
    """Steps already taken in the episode in progress when the segment starts."""
    max_episode_length: int
    """The loop resets the environment after a step that brings the episode to this length."""

    @property
    def end(self) -> int:
        return self.first_step + self.steps

    @property
    def uses_policy(self) -> bool:
        """Whether any step acts with the policy (otherwise it needs no actor)."""
        return self.end > self.start_steps

    def split(self, steps: int, episode_length: int) -> tuple[Segment, Segment]:
        """The first `steps` steps, and the rest starting at `episode_length` into its episode."""
        head = Segment(self.first_step, steps, self.start_steps, self.episode_length, self.max_episode_length)
        tail = Segment(self.first_step + steps, self.steps - steps, self.start_steps, episode_length,
                       self.max_episode_length)
        return head, tail


@dataclass
class SegmentResult:
    transitions: list[Transition]
    observation: np.ndarray
    """What the next step acts on (a reset's observation when the last step ended its episode)."""
    episode_lengths: list[int]
    """For each transition, the length of its episode after it; 0: the loop reset the env after it."""


def is_decision_point(t: int, cfg: TrainConfig) -> bool:
    """Whether the loop updates or ends an epoch after step t (so the policy may change)."""
    return (t >= cfg.update_after and t % cfg.update_every == 0) or (t + 1) % cfg.steps_per_epoch == 0


def segment_from(t: int, cfg: TrainConfig, total_steps: int, episode_length: int) -> Segment:
    """The segment that starts at step t: up to and including the next decision point."""
    end = t
    while end < total_steps - 1 and not is_decision_point(end, cfg):
        end += 1
    return Segment(first_step=t, steps=end - t + 1, start_steps=cfg.start_steps,
                   episode_length=episode_length, max_episode_length=cfg.max_ep_len)


def ends_episode(transition: Transition, episode_length: int, segment: Segment) -> bool:
    """Whether the loop resets after `transition`, the `episode_length`-th step of its episode."""
    return transition.done or episode_length >= segment.max_episode_length


def take_steps(env: EnvPort, segment: Segment, observation: np.ndarray, agent: Agent | None,
               rng: np.random.Generator) -> SegmentResult:
    """Take `segment`'s steps on `env`, acting on `observation` first, as the teacher's loop does.

    Uniform random actions (from `rng`) before `start_steps`, then `agent.act` with
    exploration; the environment is reset after every step that ends its episode or
    reaches `max_episode_length`. `agent` may be None when the segment never uses it.
    """
    spec = env.spec
    low = np.asarray(spec.action_low, dtype=np.float64)
    high = np.asarray(spec.action_high, dtype=np.float64)
    if segment.uses_policy and agent is None:
        raise DcurError(f"steps {segment.first_step}..{segment.end - 1} act with the policy, "
                        f"but no agent was given")
    transitions, lengths = [], []
    episode_length = segment.episode_length
    obs = observation
    for t in range(segment.first_step, segment.end):
        action = rng.uniform(low, high) if t < segment.start_steps else agent.act(obs[None], False, [rng])[0]
        transition = env.step(action)
        transitions.append(transition)
        episode_length += 1
        obs = transition.next_observation
        if ends_episode(transition, episode_length, segment):
            obs = env.reset()
            episode_length = 0
        lengths.append(episode_length)
    return SegmentResult(transitions, obs, lengths)


@runtime_checkable
class SegmentPort(Protocol):
    """An environment that takes a whole segment itself (the simulator node's client does)."""

    def act_segment(self, segment: Segment, observation: np.ndarray, agent: Agent | None,
                    rng: np.random.Generator) -> SegmentResult: ...


def act_segment(env: EnvPort, segment: Segment, observation: np.ndarray, agent: Agent | None,
                rng: np.random.Generator) -> SegmentResult:
    """`segment`'s steps: by `env` itself when it is a `SegmentPort`, else stepped one by one here."""
    if isinstance(env, SegmentPort):
        return env.act_segment(segment, observation, agent, rng)
    return take_steps(env, segment, observation, agent, rng)


def episode_lengths_after(transitions: list[Transition], segment: Segment) -> list[int]:
    """For each transition of a segment taken elsewhere, the length of its episode after it (0: the
    loop reset after it), as `take_steps` reports them in `SegmentResult.episode_lengths`."""
    lengths, episode_length = [], segment.episode_length
    for transition in transitions:
        episode_length += 1
        if ends_episode(transition, episode_length, segment):
            episode_length = 0
        lengths.append(episode_length)
    return lengths


# The acting policy and the random streams, as they travel to the simulator and back.

def policy_description(agent: Agent) -> str:
    """JSON of `agent`'s algorithm and config: enough to build an agent that acts as it does."""
    return json.dumps({"algo": agent.algo, "config": to_dict(agent.config)}, sort_keys=True)


def actor_parameters(agent: Agent) -> np.ndarray:
    """The actor's parameters and buffers (its state dict, in order), flat, float32."""
    import torch

    with torch.no_grad():
        return torch.cat([value.reshape(-1) for value in agent.actor.state_dict().values()]).numpy()


def load_actor_parameters(agent: Agent, flat: np.ndarray) -> None:
    """Copy `actor_parameters`' flat values into `agent`'s actor; DcurError if the sizes differ."""
    import torch

    state = agent.actor.state_dict()
    expected = sum(value.numel() for value in state.values())
    if flat.size != expected:
        raise DcurError(f"the actor has {expected} parameters, {flat.size} were sent")
    source = torch.from_numpy(np.ascontiguousarray(flat, dtype=np.float32))
    offset = 0
    with torch.no_grad():
        for value in state.values():
            value.copy_(source[offset:offset + value.numel()].view_as(value))
            offset += value.numel()


def torch_stream(agent: Agent) -> bytes:
    """The state of the acting member's torch generator (SAC samples its actions from it)."""
    return agent.generators[0].get_state().numpy().tobytes()


def set_torch_stream(agent: Agent, state: bytes) -> None:
    """Give the acting member's torch generator the state `torch_stream` wrote."""
    import torch

    agent.generators[0].set_state(torch.frombuffer(bytearray(state), dtype=torch.uint8))


def generator_state(rng: np.random.Generator) -> str:
    """JSON of `rng`'s bit generator state (exact: Python ints of any size)."""
    return json.dumps(rng.bit_generator.state)


def set_generator_state(rng: np.random.Generator, text: str) -> None:
    """Give `rng` the state `generator_state` wrote; DcurError if it is not one of its kind."""
    try:
        state = json.loads(text)
        rng.bit_generator.state = state
    except (ValueError, TypeError, KeyError) as exc:
        raise DcurError(f"not a state of a {type(rng.bit_generator).__name__} generator: {exc}") from None


def generator_from_state(text: str) -> np.random.Generator:
    """A numpy Generator in the state `generator_state` wrote."""
    try:
        name = json.loads(text)["bit_generator"]
        bit_generator = getattr(np.random, name)()
    except (ValueError, TypeError, KeyError, AttributeError) as exc:
        raise DcurError(f"not a numpy generator state: {exc}") from None
    rng = np.random.Generator(bit_generator)
    set_generator_state(rng, text)
    return rng


class SegmentServer:
    """The simulator's side of `sim/act`: an acting copy of the teacher's policy, and `take_steps`.

    The acting agent is built once per policy description (algorithm and config) and
    gets the actor's parameters of every request; torch is imported with the first
    request that acts with a policy.
    """

    def __init__(self) -> None:
        self._agents: dict[str, Any] = {}

    def prepare(self, spec: Any) -> None:
        """Import torch and build one agent of each teacher algorithm now, so that the first request
        that acts does not wait for the imports."""
        from dcur_ros.algos import make_agent

        for algo in TEACH_ALGOS:
            make_agent(algo, spec, None, seeds=[0])

    def _agent(self, spec: Any, policy: str, actor: np.ndarray) -> Agent:
        agent = self._agents.get(policy)
        if agent is None:
            from dcur_ros.algos import make_agent

            try:
                described = json.loads(policy)
                algo = described["algo"]
                config = algorithm(algo).config(**{key: tuple(value) if isinstance(value, list) else value
                                                   for key, value in described["config"].items()})
            except (ValueError, TypeError, KeyError, DcurError) as exc:
                raise DcurError(f"not a policy description: {exc}") from None
            agent = make_agent(algo, spec, config, seeds=[0])
            self._agents = {policy: agent}  # a simulator serves one teacher: keep only the latest
        load_actor_parameters(agent, actor)
        return agent

    def take(self, env: EnvPort, segment: Segment, observation: np.ndarray, policy: str, actor: np.ndarray,
             torch_threads: int, rng_state: str, torch_rng_state: bytes) -> tuple[SegmentResult, str, bytes]:
        """Run `take_steps` with the request's policy and streams; returns them after it, too."""
        if not 0 <= segment.steps <= MAX_SEGMENT_STEPS:
            raise DcurError(f"a request takes at most {MAX_SEGMENT_STEPS} steps, not {segment.steps}")
        if segment.max_episode_length < 1:
            raise DcurError(f"max_episode_length must be at least 1, got {segment.max_episode_length}")
        rng = generator_from_state(rng_state)
        agent = None
        if segment.uses_policy:
            from dcur_ros.algos.numerics import use_run_numerics

            if not policy:
                raise DcurError(f"steps {segment.first_step}..{segment.end - 1} act with the policy, "
                                f"but the request has none")
            # Per segment: the mode belongs to the calling thread, and the server does not own its threads.
            use_run_numerics(torch_threads or None)
            agent = self._agent(env.spec, policy, actor)
            if torch_rng_state:
                set_torch_stream(agent, torch_rng_state)
        result = take_steps(env, segment, observation, agent, rng)
        torch_after = b""
        if segment.uses_policy and torch_rng_state:
            torch_after = torch_stream(agent)
        return result, generator_state(rng), torch_after
