"""Saving and loading a trained agent (the teacher's final policy, say).

A checkpoint holds the algorithm, the environment spec, the run config and the
agent's state dict, so `load_agent` can rebuild the agent without any other file.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import torch

from dcur_ros.config import RunConfig, apply_overrides, default_algo_config, to_dict
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

POLICY_FILE = "policy.pt"


def save_agent(path: Path, agent: Any, cfg: RunConfig, spec: EnvSpec) -> Path:
    """Write `agent` with what is needed to rebuild it; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({
        "algo": cfg.algo_name,
        "algo_config": to_dict(cfg.algo),
        "run_config": to_dict(cfg),
        "spec": dataclasses.asdict(spec),
        "state_dict": agent.state_dict(),
    }, path)
    return path


def load_agent(path: Path) -> tuple[Any, EnvSpec, dict[str, Any]]:
    """The agent, its environment spec, and the run config it was trained with."""
    from dcur_ros.algos import make_agent

    path = Path(path)
    if path.is_dir():
        path = path / POLICY_FILE
    if not path.exists():
        raise DcurError(f"no saved policy at {path}")
    try:
        saved = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a truncated or foreign file: say so in one line
        raise DcurError(f"cannot read policy {path}: {exc}") from None
    spec_fields = dict(saved["spec"])
    spec_fields["action_low"] = tuple(spec_fields["action_low"])
    spec_fields["action_high"] = tuple(spec_fields["action_high"])
    spec = EnvSpec(**spec_fields)
    algo = saved["algo"]
    overrides = [f"{key}={_as_text(value)}" for key, value in saved["algo_config"].items()
                 if value is not None]
    algo_config = apply_overrides(default_algo_config(algo), overrides)
    agent = make_agent(algo, spec, algo_config, seed=0)
    agent.load_state_dict(saved["state_dict"])
    return agent, spec, saved["run_config"]


def _as_text(value: Any) -> str:
    if isinstance(value, list | tuple):
        return ",".join(str(v) for v in value)
    return str(value)
