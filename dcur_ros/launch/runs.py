"""A run's loop with its files: the part that in-process runs and the ROS nodes share.

`execute_teach` and `execute_learn` build the agent, open the run log (config.json,
progress.csv, test_returns.csv), run the loop of `dcur_ros.teach` or `dcur_ros.learn`
against whatever environments and teacher data they are handed (gymnasium in this
process, or the simulator and player nodes over ROS), and save the final policy.
Because both paths call these, the same run with the same seed writes the same files.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord
from dcur_ros.run import LearnRun, TeachRun
from dcur_ros.transitions import EnvPort, EvaluationResult, TransitionSink

OnEpoch = Callable[[EpochRecord, EvaluationResult], None]


def execute_teach(run: TeachRun, env: EnvPort, test_env: EnvPort, sink: TransitionSink | None,
                  on_epoch: OnEpoch | None = None, overwrite: bool | None = None) -> list[EpochRecord]:
    """Train the teacher of `run` in `env`, testing in `test_env`; every step goes to `sink`."""
    from dcur_ros.algos import make_agent
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.runlog import RunLog
    from dcur_ros.teach import run_teacher

    spec = env.spec
    if spec.env_id != run.env_id:
        raise DcurError(f"the run is for {run.env_id}, but the environment is {spec.env_id}")
    agent = make_agent(run.algo, spec, run.config.algo, run.seed)
    document = {**run.to_dict(), "producer": run.producer}
    with RunLog(run.out, document, overwrite=run.overwrite if overwrite is None else overwrite) as runlog:
        def log_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            runlog.write_epoch(record, evaluation)
            if on_epoch is not None:
                on_epoch(record, evaluation)

        records = run_teacher(agent, run.config.train, env, test_env, sink=sink, on_epoch=log_epoch)
    save_agent(run.out / POLICY_FILE, agent, run.config, spec)
    return records


def execute_learn(run: LearnRun, data: Any, online_env: EnvPort | None, test_env: EnvPort,
                  teacher_provenance: dict[str, Any] | None = None, on_epoch: OnEpoch | None = None,
                  overwrite: bool | None = None) -> list[EpochRecord]:
    """Train the student of `run` from `data` (a `dcur_ros.learn.StudentData`), testing in `test_env`."""
    from dcur_ros.algos import make_agent
    from dcur_ros.learn import run_student
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.runlog import RunLog

    spec = test_env.spec
    agent = make_agent(run.algo, spec, run.config.algo, run.seed)
    document = {**run.to_dict(), "env_id": spec.env_id, "producer": run.producer,
                "teacher_size": data.teacher.n}
    if teacher_provenance is None:
        from dcur_ros.bag.reader import check_bag_dir, read_custom_data
        from dcur_ros.bag.schema import decode_provenance

        # Over ROS the student never opens the bag; its metadata still names the teacher data.
        teacher_provenance = decode_provenance(read_custom_data(check_bag_dir(run.bag)))
    document["teacher_provenance"] = dict(teacher_provenance)
    with RunLog(run.out, document, overwrite=run.overwrite if overwrite is None else overwrite) as runlog:
        def log_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            runlog.write_epoch(record, evaluation)
            if on_epoch is not None:
                on_epoch(record, evaluation)

        records = run_student(agent, run.config.train, data, online_env if run.online_percent else None,
                              run.online_percent, test_env, on_epoch=log_epoch)
    save_agent(run.out / POLICY_FILE, agent, run.config, spec)
    return records
