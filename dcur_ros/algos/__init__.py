"""The learning agents: TD3 and SAC (teachers and students) and BCQ (students), over M >= 1 members.

`make_agent(algo, spec, config, seeds)` builds one agent of the registered algorithm `algo`
(`dcur_ros.config.ALGORITHMS`) whose member m starts from `seeds[m]`: a single run is an
agent of one member, a cohort's students are the members of one agent
(`dcur_ros.algos.agent`). Each algorithm is one file that reads top to bottom (`td3`, `sac`,
`bcq`: its update, its acting and its deterministic policy for export); `nets` holds the
member-axis layers and optimizers.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dcur_ros.algos.agent import MemberAgent, resolve_device
from dcur_ros.algos.numerics import use_run_numerics
from dcur_ros.config import AlgoConfig, algorithm
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

Agent = MemberAgent


def make_agent(algo: str, spec: EnvSpec, config: AlgoConfig | None, seeds: Sequence[int],
               device: str | torch.device = "cpu") -> MemberAgent:
    """A fresh agent for `spec` with one member per seed, member m's networks initialised from `seeds[m]`.

    `config` None means the defaults of `algo`; a config of another algorithm is an error.
    """
    entry = algorithm(algo.lower())
    expected = entry.config
    if config is None:
        config = expected()
    if not isinstance(config, expected):
        raise DcurError(f"{entry.name} needs a {expected.__name__}, got {type(config).__name__}")
    if not seeds:
        raise DcurError("an agent needs at least one member (seed)")
    config.validate()
    use_run_numerics()  # before any network exists (see dcur_ros.algos.numerics)
    low, high = np.asarray(spec.action_low), np.asarray(spec.action_high)
    if not np.allclose(low, -high) or not np.allclose(high, high[0]):
        # SpinningUp's actors scale tanh by one symmetric bound; other boxes would be wrong.
        raise DcurError(
            f"{spec.env_id}: action bounds must be symmetric and equal in every component, "
            f"got [{list(spec.action_low)}, {list(spec.action_high)}]"
        )
    resolved = device if isinstance(device, torch.device) else resolve_device(device)
    return entry.agent_class()(spec, config, seeds, resolved)
