"""A trained policy on disk (policy.pt): one member of an agent, with what is needed to rebuild it.

`save_policy(path, agent, member, cfg, spec)` writes member `member` of `agent` (a single
run's only member, or a cohort's member m) as the state of an agent of one member,
together with the algorithm, the environment spec and the run config. `load_policy(path)`
is the one way to read it back: it returns a `Policy` (the agent of one member, acting on
one observation at a time), the spec and the run config, without any other file.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from dcur_ros.algos import Agent, make_agent
from dcur_ros.config import RunConfig, config_from_values, to_dict
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

if TYPE_CHECKING:
    from dcur_ros.run import LearnRun

POLICY_FILE = "policy.pt"
POLICY_FORMAT = "dcur-policy-2"
"""policy.pt's layout: "state_dict" is an agent of one member (`dcur_ros.algos.agent.AGENT_FORMAT`)."""


@dataclasses.dataclass(frozen=True)
class Policy:
    """A saved policy: an agent of one member, acting on one observation at a time."""

    agent: Agent

    @property
    def algo(self) -> str:
        return self.agent.algo

    @property
    def spec(self) -> EnvSpec:
        return self.agent.spec

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        """The action (float64, within the bounds) for one observation, as the agent's `act` gives it."""
        return self.agent.act(np.asarray(obs, dtype=np.float64)[None], deterministic, [rng])[0]


def save_policy(path: Path, agent: Agent, member: int, cfg: RunConfig, spec: EnvSpec) -> Path:
    """Write member `member` of `agent` with what is needed to rebuild it; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "format": POLICY_FORMAT,
        "algo": cfg.algo_name,
        "algo_config": to_dict(cfg.algo),
        "run_config": to_dict(cfg),
        "spec": dataclasses.asdict(spec),
        "state_dict": agent.member_state_dict(member),
    }, path)
    return path


def save_member_policies(members: Sequence[LearnRun], agent: Agent, spec: EnvSpec) -> None:
    """Each member's final policy to its own policy.pt (member m of `agent` is `members[m]`)."""
    for m, member in enumerate(members):
        save_policy(member.out / POLICY_FILE, agent, m, member.config, spec)


def load_policy(path: Path) -> tuple[Policy, EnvSpec, dict[str, Any]]:
    """The policy saved at `path` (a policy.pt, or a run directory holding one), its spec and run config."""
    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise DcurError(f"no saved policy at {path}")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say so in one line
        raise DcurError(f"cannot read policy {path}: {exc}") from None
    if not isinstance(saved, dict) or saved.get("format") != POLICY_FORMAT:
        raise DcurError(f"{path} was written by dcur-ros before TD3, SAC and BCQ had one implementation "
                        f"over a member axis (not format {POLICY_FORMAT}); it cannot be loaded, "
                        f"train the run again")
    spec_fields = dict(saved["spec"])
    spec_fields["action_low"] = tuple(spec_fields["action_low"])
    spec_fields["action_high"] = tuple(spec_fields["action_high"])
    spec = EnvSpec(**spec_fields)
    algo = saved["algo"]
    algo_config = config_from_values(algo, {f"algo.{key}": value
                                            for key, value in saved["algo_config"].items()}).algo
    state = saved["state_dict"]
    agent = make_agent(algo, spec, algo_config, seeds=state.get("seeds") or [0])
    agent.load_state_dict(state)
    return Policy(agent), spec, saved["run_config"]
