"""A run's loop with its files: the part that in-process runs and the ROS nodes share.

`execute_teach` and `execute_learn` build the agent, open the run log (config.json,
progress.csv, test_returns.csv) and, unless the run has `tensorboard` off, its
TensorBoard scalars (OUT/tensorboard/, `dcur_ros.results.tensorboard`), run the loop
of `dcur_ros.teach` or `dcur_ros.learn` against whatever environments and teacher data
they are handed (gymnasium in this process, or the simulator and player nodes over
ROS), and save the final policy. Because both paths call these, the same run with the
same seed writes the same files.

Both checkpoint the loop every `run.checkpoint_every` epochs (OUT/checkpoint,
`dcur_ros.results.resume`); handed a loaded checkpoint (`resume`), they load the agent,
keep the CSV rows up to its epoch and continue the loop from it. The environments (and
a teacher's bag) must already have been brought to the checkpoint by the launcher.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord
from dcur_ros.run import LearnRun, TeachRun
from dcur_ros.transitions import EnvPort, EvaluationResult, TransitionSink

OnEpoch = Callable[[EpochRecord, EvaluationResult], None]


def _open_logs(stack: contextlib.ExitStack, run: TeachRun | LearnRun, document: dict[str, Any],
               overwrite: bool, resume: Any) -> tuple[Any, Any]:
    """The run log and TensorBoard log of a run; a resumed run keeps its rows up to the checkpoint."""
    from dcur_ros.results.resume import reopen_runlog
    from dcur_ros.results.runlog import RunLog
    from dcur_ros.results.tensorboard import open_tensorboard

    if resume is None:
        # RunLog first: it refuses a non-empty run directory, which OUT/tensorboard would make it.
        runlog = stack.enter_context(RunLog(run.out, document, overwrite=overwrite))
        return runlog, stack.enter_context(open_tensorboard(run.out, run.tensorboard, overwrite))
    board = stack.enter_context(open_tensorboard(run.out, run.tensorboard, True))
    return stack.enter_context(reopen_runlog(run.out, document, resume.epoch, board)), board


def execute_teach(run: TeachRun, env: EnvPort, test_env: EnvPort, sink: TransitionSink | None,
                  on_epoch: OnEpoch | None = None, overwrite: bool | None = None, resume: Any = None,
                  before_checkpoint: Callable[[Any], None] | None = None) -> list[EpochRecord]:
    """Train the teacher of `run` in `env`, testing in `test_env`; every step goes to `sink`.

    `resume` is a loaded checkpoint (`dcur_ros.results.resume.load_checkpoint`) to continue
    from; `before_checkpoint(state)` runs before each checkpoint is written.
    """
    from dcur_ros.algos import make_agent
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.resume import Checkpointer
    from dcur_ros.teach import run_teacher

    spec = env.spec
    if spec.env_id != run.env_id:
        raise DcurError(f"the run is for {run.env_id}, but the environment is {spec.env_id}")
    agent = make_agent(run.algo, spec, run.config.algo, run.seed)
    if resume is not None:
        agent.load_state_dict(resume.agent_state)
    document = {**run.to_dict(), "producer": run.producer}
    overwrite = run.overwrite if overwrite is None else overwrite
    with contextlib.ExitStack() as stack:
        runlog, board = _open_logs(stack, run, document, overwrite, resume)

        def log_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            runlog.write_epoch(record, evaluation)
            board.write_epoch(record)
            if on_epoch is not None:
                on_epoch(record, evaluation)

        checkpoint = None
        if run.checkpoint_every:
            checkpoint = Checkpointer(run.out, agent, "teacher", before=before_checkpoint, start=resume)
        records = run_teacher(agent, run.config.train, env, test_env, sink=sink, on_epoch=log_epoch,
                              checkpoint=checkpoint, checkpoint_every=run.checkpoint_every,
                              resume=None if resume is None else resume.loop, evaluation=run.evaluation)
    save_agent(run.out / POLICY_FILE, agent, run.config, spec)
    return records


def execute_learn(run: LearnRun, data: Any, online_env: EnvPort | None, test_env: EnvPort,
                  teacher_provenance: dict[str, Any] | None = None, on_epoch: OnEpoch | None = None,
                  overwrite: bool | None = None, resume: Any = None) -> list[EpochRecord]:
    """Train the student of `run` from `data` (a `dcur_ros.learn.StudentData`), testing in `test_env`.

    `resume` is a loaded student checkpoint to continue from.
    """
    from dcur_ros.algos import make_agent
    from dcur_ros.learn import run_student
    from dcur_ros.results.checkpoint import POLICY_FILE, save_agent
    from dcur_ros.results.resume import Checkpointer

    spec = test_env.spec
    agent = make_agent(run.algo, spec, run.config.algo, run.seed)
    if resume is not None:
        agent.load_state_dict(resume.agent_state)
    document = {**run.to_dict(), "env_id": spec.env_id, "producer": run.producer,
                "teacher_size": data.teacher.n}
    if teacher_provenance is None:
        from dcur_ros.bag.reader import check_bag_dir, read_custom_data
        from dcur_ros.bag.schema import decode_provenance

        # Over ROS the student never opens the bag; its metadata still names the teacher data.
        teacher_provenance = decode_provenance(read_custom_data(check_bag_dir(run.bag)))
    document["teacher_provenance"] = dict(teacher_provenance)
    overwrite = run.overwrite if overwrite is None else overwrite
    with contextlib.ExitStack() as stack:
        runlog, board = _open_logs(stack, run, document, overwrite, resume)

        def log_epoch(record: EpochRecord, evaluation: EvaluationResult) -> None:
            runlog.write_epoch(record, evaluation)
            board.write_epoch(record)
            if on_epoch is not None:
                on_epoch(record, evaluation)

        checkpoint = None
        if run.checkpoint_every:
            checkpoint = Checkpointer(run.out, agent, "student", start=resume)
        records = run_student(agent, run.config.train, data, online_env if run.online_percent else None,
                              run.online_percent, test_env, on_epoch=log_epoch, checkpoint=checkpoint,
                              checkpoint_every=run.checkpoint_every,
                              resume=None if resume is None else resume.loop, evaluation=run.evaluation)
    save_agent(run.out / POLICY_FILE, agent, run.config, spec)
    return records
