"""Runs in this process: gymnasium environments, the bag written directly, no ROS.

`teach_in_process(run)` writes OUT/bag (the teacher's full history) and the run files;
`learn_in_process(cohort)` loads the whole bag once and trains every member of a cohort
(a single student: a cohort of one) under its curriculum, each member with its own
training and test environment, seeded as its single run's. With the same seeds the
results equal the same runs over ROS.

A run with `resume` continues from OUT/checkpoint (`dcur_ros.results.resume`,
`dcur_ros.results.student_checkpoint`): the environments are replayed to the
checkpoint's state; a teacher's bag is recovered if its writer died and cut back to the
checkpoint, and the bag writer continues it (a new storage file). Without a checkpoint
the run starts again from the beginning.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from dcur_ros.bag.reader import load_teacher_bag
from dcur_ros.bag.writer import BagWriter
from dcur_ros.buffers import TeacherData
from dcur_ros.cohort.data import InProcessCohortData
from dcur_ros.curriculum import CurriculumSchedule
from dcur_ros.envstate import restore_simulator
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.resuming import start_cohort, start_run, write_cohort_file
from dcur_ros.launch.training import execute_learn, execute_teach
from dcur_ros.learn import check_teacher_data
from dcur_ros.provenance import teacher_provenance
from dcur_ros.results.resume import prepare_bag
from dcur_ros.run import LearnCohort, LearnRun, TeachRun, as_cohort
from dcur_ros.sim import Simulator, make_envs
from dcur_ros.transitions import EvaluationResult


@contextlib.contextmanager
def progress_bar(epochs: int, desc: str, show: bool = True,
                 initial: int = 0) -> Iterator[Callable[[EpochRecord], None]]:
    """A tqdm bar over epochs that shows the latest test return; yields its update callback."""
    from tqdm import tqdm

    bar = tqdm(total=epochs, initial=initial, desc=desc, unit="epoch", disable=None if show else True)

    def update(record: EpochRecord) -> None:
        bar.set_postfix(test_return=f"{record.test_return_mean:.1f}", refresh=False)
        bar.update(1)

    try:
        yield update
    finally:
        bar.close()


def teach_in_process(run: TeachRun, show_progress: bool = True) -> None:
    if run.ros:
        run = run.replace(ros=False, namespace="")
    start = start_run(run)
    if start.done:
        return
    loaded = start.loaded
    env, test_env = make_envs(run.env_id, run.seed, run.config.train.max_ep_len)
    try:
        if loaded is not None:
            restore_simulator(env, loaded.loop.train_env, "training environment")
            restore_simulator(test_env, loaded.loop.test_env, "test environment")
            prepare_bag(run.bag_path, loaded)
        with BagWriter(run.bag_path, teacher_provenance(run, env.spec), overwrite=run.overwrite or run.resume,
                       append=loaded is not None, compression=run.compression,
                       max_bag_size=run.max_bag_size) as bag, \
                progress_bar(run.config.train.epochs, f"teach {run.algo} {run.env_id}", show_progress,
                             initial=0 if loaded is None else loaded.epoch) as bar:
            def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
                bar(record)

            execute_teach(run, env, test_env, sink=bag, on_epoch=on_epoch, overwrite=True, resume=loaded)
    finally:
        env.close()
        test_env.close()


def learn_in_process(run: LearnRun | LearnCohort, show_progress: bool = True) -> None:
    """Train a student, or every member of a cohort, in this process."""
    cohort = as_cohort(run)
    if cohort.ros:
        cohort = cohort.replace(ros=False, namespace="")
    start = start_cohort(cohort)
    if start.done:
        return
    loaded = start.loaded
    first = cohort.members[0]
    train = first.config.train
    bag = load_teacher_bag(first.bag)
    env_id = first.env_id_of_data(bag.provenance)
    envs: list[tuple[Simulator, Simulator]] = []
    try:
        for member in cohort.members:
            envs.append(make_envs(env_id, member.seed, train.max_ep_len))
        if loaded is not None:
            for m, (env, test_env) in enumerate(envs):
                if loaded.loop.online_envs is not None:
                    restore_simulator(env, loaded.loop.online_envs[m], f"member {m}'s online environment")
                restore_simulator(test_env, loaded.loop.test_envs[m], f"member {m}'s test environment")
        teacher = TeacherData.from_arrays(bag.arrays)
        check_teacher_data(teacher, envs[0][1].spec)
        schedules = [CurriculumSchedule(m.curriculum, n=teacher.n, start_step=train.update_after,
                                        refresh_every=train.update_every) for m in cohort.members]
        write_cohort_file(cohort)
        desc = f"learn {first.algo} {first.curriculum.spec}" if cohort.single \
            else f"learn {first.algo} cohort of {len(cohort.members)}"
        initial = 0 if loaded is None else loaded.epoch
        with progress_bar(train.epochs, desc, show_progress, initial=initial) as bar:
            def on_epoch(m: int, record: EpochRecord, _evaluation: EvaluationResult) -> None:
                if m == len(cohort.members) - 1:
                    bar(record)

            execute_learn(cohort, InProcessCohortData(teacher, schedules), [env for env, _ in envs],
                          [test for _, test in envs], teacher_provenance=bag.provenance, on_epoch=on_epoch,
                          resume=loaded)
    finally:
        for env, test_env in envs:
            env.close()
            test_env.close()
