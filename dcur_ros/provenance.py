"""What a bag records of where its transitions come from (metadata.yaml custom_data).

`spec_provenance` describes the environment, `teacher_provenance` the teach run that
recorded the bag; a student reads them back to know its teacher.
"""

from __future__ import annotations

import json

from dcur_ros import __version__
from dcur_ros.config import to_dict
from dcur_ros.run import TeachRun
from dcur_ros.transitions import EnvSpec


def spec_provenance(spec: EnvSpec, seed: int | None = None) -> dict[str, object]:
    """What a bag records of the environment its transitions come from."""
    record: dict[str, object] = {
        "dcur.env_id": spec.env_id,
        "dcur.observation_dim": spec.observation_dim,
        "dcur.action_dim": spec.action_dim,
        "dcur.action_low": list(spec.action_low),
        "dcur.action_high": list(spec.action_high),
        "dcur.max_episode_steps": spec.max_episode_steps,
    }
    if seed is not None:
        record["dcur.seed"] = int(seed)
    return record


def teacher_provenance(run: TeachRun, spec: EnvSpec | None = None) -> dict[str, object]:
    """The provenance record of a teach run's bag.

    Over ROS the logger fills the environment's part from the simulator's describe
    service (`spec` None here); in-process it comes from the environment itself.
    """
    record: dict[str, object] = {
        "dcur.version": __version__,
        "dcur.producer": run.producer,
        "dcur.algo": run.algo,
        "dcur.seed": run.seed,
        "dcur.hyperparameters": json.dumps(to_dict(run.config), sort_keys=True),
    }
    if run.namespace:
        record["dcur.namespace"] = run.namespace
    if spec is not None:
        record.update(spec_provenance(spec, run.seed))
    return record
