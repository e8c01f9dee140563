"""Runs in this process: gymnasium environments, the bag written directly, no ROS.

`teach_in_process(run)` writes OUT/bag (the teacher's full history) and the run files;
`learn_in_process(run)` loads the whole bag and trains the student under its
curriculum. With the same seed the results equal the same run over ROS.

A run with `resume` continues from OUT/checkpoint (`dcur_ros.results.resume`): the
environments are replayed to the checkpoint's state, the bag is recovered if its writer
died and cut back to the checkpoint, and the bag writer continues it (a new storage
file). Without a checkpoint the run starts again from the beginning.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from dcur_ros.bag.reader import load_teacher_bag
from dcur_ros.bag.writer import BagWriter
from dcur_ros.buffers import TeacherData
from dcur_ros.curriculum import CurriculumSchedule
from dcur_ros.envstate import restore_simulator
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.resuming import start_run
from dcur_ros.launch.training import execute_learn, execute_teach
from dcur_ros.learn import InProcessStudentData, check_teacher_data
from dcur_ros.provenance import teacher_provenance
from dcur_ros.results.resume import prepare_bag
from dcur_ros.run import LearnRun, TeachRun
from dcur_ros.sim import make_envs
from dcur_ros.transitions import EvaluationResult

RunT = TypeVar("RunT", TeachRun, LearnRun)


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


def _begin(run: RunT) -> tuple[RunT, Any] | None:
    """`run` as it runs here (in-process) and the checkpoint it resumes from; None: nothing left to do.

    A fresh run's directory is checked (and emptied with `overwrite`) here.
    """
    if run.ros:
        run = run.replace(ros=False, namespace="")
    start = start_run(run)
    return None if start.done else (run, start.loaded)


def teach_in_process(run: TeachRun, show_progress: bool = True) -> None:
    begun = _begin(run)
    if begun is None:
        return
    run, loaded = begun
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


def learn_in_process(run: LearnRun, show_progress: bool = True) -> None:
    begun = _begin(run)
    if begun is None:
        return
    run, loaded = begun
    bag = load_teacher_bag(run.bag)
    env_id = run.env_id_of_data(bag.provenance)
    train = run.config.train
    env, test_env = make_envs(env_id, train.seed, train.max_ep_len)
    try:
        teacher = TeacherData.from_arrays(bag.arrays)
        check_teacher_data(teacher, test_env.spec)
        schedule = CurriculumSchedule(run.curriculum, n=teacher.n, start_step=train.update_after,
                                      refresh_every=train.update_every)
        if loaded is not None:
            if loaded.loop.online_envs is not None:
                restore_simulator(env, loaded.loop.online_envs[0], "online environment")
            restore_simulator(test_env, loaded.loop.test_envs[0], "test environment")
        with progress_bar(train.epochs, f"learn {run.algo} {run.curriculum.spec}", show_progress,
                          initial=0 if loaded is None else loaded.epoch) as bar:
            def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
                bar(record)

            execute_learn(run, InProcessStudentData(teacher, schedule), env, test_env,
                          teacher_provenance=bag.provenance, on_epoch=on_epoch,
                          overwrite=True if run.resume else None, resume=loaded)
    finally:
        env.close()
        test_env.close()
