"""The learning agents: TD3 and SAC (teachers and students) and BCQ (students).

`make_agent(algo, spec, config, seed)` builds one. Every agent has the same small
interface (`Agent`), which is all that the teacher and student loops use.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.config import ALGO_CONFIGS, AlgoConfig, default_algo_config
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

if TYPE_CHECKING:
    from dcur_ros.buffers import Batch

ALGOS = tuple(ALGO_CONFIGS)
"""The algorithm names that `make_agent` accepts."""


class Agent(Protocol):
    algo: str
    spec: EnvSpec
    config: AlgoConfig

    @property
    def batch_size(self) -> int: ...

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        """An action (float64, within the bounds) for one observation.

        With `deterministic` false TD3 adds N(0, act_noise) noise drawn from `rng` and
        SAC samples its policy with torch's (seeded) generator. BCQ, as Fujimoto's,
        decodes fresh latents at every call, deterministic or not, from a generator of
        its own (seeded with the agent), so acting never moves the global torch RNG.
        """
        ...

    def update(self, batch: Batch, step: int) -> dict[str, float]:
        """One gradient step; returns `loss_q`, `q1`, `q2` and, when the actor moved, `loss_pi`."""
        ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def make_agent(algo: str, spec: EnvSpec, config: AlgoConfig | None, seed: int) -> Agent:
    """A fresh agent for `spec`, its networks initialised from `seed`.

    `config` None means the defaults of `algo`; a config of another algorithm is an error.
    """
    algo = algo.lower()
    if config is None:
        config = default_algo_config(algo)
    expected = ALGO_CONFIGS.get(algo)
    if expected is None:
        raise DcurError(f"unknown algorithm {algo!r}; choose one of {list(ALGOS)}")
    if not isinstance(config, expected):
        raise DcurError(f"{algo} needs a {expected.__name__}, got {type(config).__name__}")
    config.validate()
    use_run_numerics()  # before any network exists (see dcur_ros.algos.numerics)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    if not np.allclose(low, -high) or not np.allclose(high, high[0]):
        # SpinningUp's actors scale tanh by one symmetric bound; other boxes would be wrong.
        raise DcurError(
            f"{spec.env_id}: action bounds must be symmetric and equal in every component, "
            f"got [{list(spec.action_low)}, {list(spec.action_high)}]"
        )
    if algo == "td3":
        from dcur_ros.algos.td3 import TD3Agent

        return TD3Agent(spec, config, seed)
    if algo == "sac":
        from dcur_ros.algos.sac import SACAgent

        return SACAgent(spec, config, seed)
    from dcur_ros.algos.bcq import BCQAgent

    return BCQAgent(spec, config, seed)
