"""Runs in this process: gymnasium environments, the bag written directly, no ROS.

`teach_in_process(run)` writes OUT/bag (the teacher's full history) and the run files;
`learn_in_process(run)` loads the whole bag and trains the student under its
curriculum. With the same seed the results equal the same run over ROS.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator

from dcur_ros.errors import DcurError
from dcur_ros.evaluation import EpochRecord
from dcur_ros.launch.runs import execute_learn, execute_teach
from dcur_ros.run import LearnRun, TeachRun, prepare_out_dir, teacher_provenance
from dcur_ros.sim import EVAL_SEED_OFFSET, Simulator
from dcur_ros.transitions import EvaluationResult


def make_envs(env_id: str, seed: int, max_ep_len: int) -> tuple[Simulator, Simulator]:
    """Training env (seed) and test env (seed + EVAL_SEED_OFFSET), capped at max_ep_len steps."""
    env = Simulator(env_id, seed)
    limit = None
    if max_ep_len < env.spec.max_episode_steps:
        # A shorter cap becomes the env's own time limit, so the bag marks it as truncation.
        env.close()
        limit = max_ep_len
        env = Simulator(env_id, seed, max_episode_steps=limit)
    return env, Simulator(env_id, seed + EVAL_SEED_OFFSET, max_episode_steps=limit)


@contextlib.contextmanager
def progress_bar(epochs: int, desc: str, show: bool = True) -> Iterator[Callable[[EpochRecord], None]]:
    """A tqdm bar over epochs that shows the latest test return; yields its update callback."""
    from tqdm import tqdm

    bar = tqdm(total=epochs, desc=desc, unit="epoch", disable=None if show else True)

    def update(record: EpochRecord) -> None:
        bar.set_postfix(test_return=f"{record.test_return_mean:.1f}", refresh=False)
        bar.update(1)

    try:
        yield update
    finally:
        bar.close()


def teach_in_process(run: TeachRun, show_progress: bool = True) -> None:
    from dcur_ros.bag.writer import BagWriter

    if run.ros:
        run = run.replace(ros=False, namespace="")
    prepare_out_dir(run.out, run.overwrite)
    env, test_env = make_envs(run.env_id, run.seed, run.config.train.max_ep_len)
    try:
        with BagWriter(run.bag_path, teacher_provenance(run, env.spec), overwrite=run.overwrite) as bag, \
                progress_bar(run.config.train.epochs, f"teach {run.algo} {run.env_id}", show_progress) as bar:
            def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
                bar(record)

            execute_teach(run, env, test_env, sink=bag, on_epoch=on_epoch, overwrite=True)
    finally:
        env.close()
        test_env.close()


def learn_in_process(run: LearnRun, show_progress: bool = True) -> None:
    from dcur_ros.bag.reader import load_teacher_bag
    from dcur_ros.buffers import TeacherData
    from dcur_ros.curriculum import CurriculumSchedule
    from dcur_ros.learn import InProcessStudentData, check_teacher_data

    if run.ros:
        run = run.replace(ros=False, namespace="")
    prepare_out_dir(run.out, run.overwrite)
    bag = load_teacher_bag(run.bag)
    env_id = run.env_id or str(bag.provenance.get("dcur.env_id") or "")
    if not env_id:
        raise DcurError(f"bag {run.bag} has no dcur.env_id in its provenance")
    train = run.config.train
    env, test_env = make_envs(env_id, train.seed, train.max_ep_len)
    try:
        teacher = TeacherData.from_arrays(bag.arrays)
        check_teacher_data(teacher, test_env.spec)
        schedule = CurriculumSchedule(run.curriculum, n=teacher.n, start_step=train.update_after,
                                      refresh_every=train.update_every)
        with progress_bar(train.epochs, f"learn {run.algo} {run.curriculum.spec}", show_progress) as bar:
            def on_epoch(record: EpochRecord, _evaluation: EvaluationResult) -> None:
                bar(record)

            execute_learn(run, InProcessStudentData(teacher, schedule), env, test_env,
                          teacher_provenance=bag.provenance, on_epoch=on_epoch)
    finally:
        env.close()
        test_env.close()
