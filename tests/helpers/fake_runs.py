"""Tiny synthetic run directories for the report tests, laid out as real teach/learn runs write them."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dcur_ros.results.runlog import RunLog

TRAIN = {"epochs": None, "steps_per_epoch": 1000, "start_steps": 2000, "update_after": 1000,
         "update_every": 50, "num_test_episodes": 10, "max_ep_len": 1000, "seed": 0, "torch_threads": 1}
TD3 = {"hidden_sizes": [256, 256], "gamma": 0.99, "polyak": 0.995, "pi_lr": 0.001, "q_lr": 0.001,
       "batch_size": 100, "act_noise": 0.1, "target_noise": 0.2, "noise_clip": 0.5, "policy_delay": 2}


def _write(out: Path, config: dict[str, Any], epoch_returns: Sequence[Sequence[float] | float],
           q1: Sequence[float] | None = None, overlap: Sequence[float] | None = None,
           epoch_seconds: Sequence[float] | None = None, env_steps_per_epoch: int = 0) -> Path:
    wall_time = 0.0
    with RunLog(out, config, overwrite=False) as log:
        for index, returns in enumerate(epoch_returns):
            if isinstance(returns, int | float):
                episodes = [float(returns)] * 10
            else:
                episodes = [float(r) for r in returns]
            epoch = index + 1
            wall_time += 0.1 if epoch_seconds is None else epoch_seconds[index]
            log.write_test_episodes(epoch, episodes, [50] * len(episodes))
            log.write({
                "epoch": epoch,
                "env_steps": env_steps_per_epoch * epoch,
                "gradient_steps": 1000 * epoch,
                "test_return_mean": sum(episodes) / len(episodes),
                "q1_mean": math.nan if q1 is None else q1[index],
                "q2_mean": math.nan if q1 is None else q1[index] * 1.01,
                "overlap": math.nan if overlap is None else overlap[index],
                "wall_time": wall_time,
            })
    return out


def teacher(out: Path, env: str = "Reacher-v5", returns: Sequence[Any] = (1.0, 2.0, 3.0), seed: int = 40,
            algo: str = "td3", epoch_seconds: Sequence[float] | None = None, **config: Any) -> Path:
    """A teach run in `out` (its bag would be out/bag) with the given per-epoch test returns."""
    document = {"command": "teach", "env_id": env, "out": str(out), "ros": False, "namespace": "",
                "overwrite": False, "bag": str(out / "bag"), "algo_name": algo,
                "train": {**TRAIN, "epochs": len(returns), "seed": seed}, "algo": dict(TD3),
                "producer": "in-process", **config}
    return _write(out, document, returns, epoch_seconds=epoch_seconds, env_steps_per_epoch=1000)


def student(out: Path, bag: Path | str, returns: Sequence[Any], *, curriculum: str = "all", seed: int = 90,
            env: str = "Reacher-v5", algo: str = "td3", online: float = 0.0, teacher_algo: str = "td3",
            train: dict[str, Any] | None = None, algo_config: dict[str, Any] | None = None,
            q1: Sequence[float] | None = None, overlap: Sequence[float] | None = None,
            epochs: int | None = None, epoch_seconds: Sequence[float] | None = None, **config: Any) -> Path:
    """A learn run in `out`, as `LearnRun.to_dict` plus what `execute_learn` adds."""
    document = {"command": "learn", "env_id": env, "bag": str(bag), "curriculum": curriculum,
                "online_percent": online, "out": str(out), "ros": True, "namespace": f"/dcur/{out.name}",
                "overwrite": False, "algo_name": algo,
                "train": {**TRAIN, "epochs": len(returns) if epochs is None else epochs, "seed": seed,
                          **(train or {})},
                "algo": {**TD3, **(algo_config or {})}, "producer": "ros", "teacher_size": 3000,
                "teacher_provenance": {"dcur.algo": teacher_algo, "dcur.seed": 40, "dcur.env_id": env,
                                       "dcur.hyperparameters": json.dumps({"algo_name": teacher_algo})},
                **config}
    return _write(out, document, returns, q1, overlap, epoch_seconds)
