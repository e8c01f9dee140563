"""A cohort's loop with its files: what the in-process launcher and the ROS student node share.

`execute_cohort` builds the cohort agent and trains it with `launch.training.train_members`,
as a single student's `execute_learn` does: every member's run log (config.json,
progress.csv, test_returns.csv and, unless turned off, TensorBoard scalars) in the
member's own directory, `dcur_ros.learn.run_students` against whatever teacher data and
environments it is handed (gymnasium here, or the player and the members' simulator
nodes over ROS), and each member's final policy (policy.pt). A member's
directory then holds the files its single run would write, with one more key in
config.json, "cohort", naming the cohort it was trained in.

`cohort_in_process` is the in-process launcher: the bag is loaded once, every member
gets its own training and test environment, seeded as its single run's.

A cohort checkpoints every `cohort.checkpoint_every` epochs to COHORT/checkpoint
(`dcur_ros.results.student_checkpoint`), here and in the ROS student node hosting a cohort
(`dcur_ros.launch.ros.cohort_over_ros`). A cohort with `resume` continues
from there: every member's environments are replayed to the checkpoint's state, the
cohort agent loads every member's state, and each member's CSVs keep their rows up to
the checkpoint's epoch. Without a checkpoint the cohort starts again from the beginning.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from dcur_ros.algos import make_agent
from dcur_ros.algos.agent import resolve_device
from dcur_ros.bag.reader import load_teacher_bag
from dcur_ros.buffers import TeacherData
from dcur_ros.cohort.data import InProcessCohortData
from dcur_ros.curriculum import CurriculumSchedule
from dcur_ros.envstate import restore_simulator
from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import EpochRecord
from dcur_ros.launch.resuming import (
    prepare_cohort_dirs,
    resume_cohort_checkpoint,
    save_missing_policies,
    write_cohort_file,
)
from dcur_ros.launch.training import bag_provenance, student_document, train_members
from dcur_ros.learn import OnMemberEpoch, check_teacher_data
from dcur_ros.results.resume import covers_all_epochs
from dcur_ros.run import LearnCohort
from dcur_ros.transitions import EnvPort, EvaluationResult


def execute_cohort(cohort: LearnCohort, data: Any, online_envs: Sequence[EnvPort] | None,
                   test_envs: Sequence[EnvPort], teacher_provenance: dict[str, Any] | None = None,
                   on_epoch: OnMemberEpoch | None = None, resume: Any = None) -> list[list[EpochRecord]]:
    """Train every member from `data` (a `CohortData`); member m tests in `test_envs[m]`.

    `resume` is a loaded cohort checkpoint (`load_student_checkpoint`) to continue from, the
    environments already brought to its state; checkpoints are written every
    `cohort.checkpoint_every` epochs.
    """
    members = cohort.members
    if len(test_envs) != len(members):
        raise DcurError(f"a cohort of {len(members)} needs as many test environments, got {len(test_envs)}")
    spec = test_envs[0].spec
    device = resolve_device(cohort.device)
    first = members[0]
    agent = make_agent(first.algo, spec, first.config.algo, cohort.seeds, device)
    if resume is not None:
        agent.load_state_dict(resume.agent_state)
    if teacher_provenance is None:
        teacher_provenance = bag_provenance(first.bag)
    documents = [student_document(member, spec.env_id, data, teacher_provenance,
                                  {"out": str(cohort.out), "members": len(members), "index": index,
                                   "device": str(device)})
                 for index, member in enumerate(members)]
    # Member directories were prepared with the cohort's (see cohort_in_process / the launcher);
    # resuming, each member's CSVs keep their rows up to the checkpoint's epoch.
    return train_members(members, documents, agent, data, online_envs, test_envs,
                         checkpoint_dir=cohort.out, checkpoint_every=cohort.checkpoint_every, overwrite=True,
                         resume=resume, on_epoch=on_epoch)


def cohort_in_process(cohort: LearnCohort, show_progress: bool = True) -> None:
    """Run `cohort` in this process: the bag loaded once, two gymnasium envs per member."""
    from dcur_ros.launch.inprocess import progress_bar  # gymnasium: not for the ROS student node
    from dcur_ros.sim import make_envs

    if cohort.ros:
        cohort = cohort.replace(ros=False, namespace="")
    loaded = resume_cohort_checkpoint(cohort)
    if loaded is None:
        prepare_cohort_dirs(cohort, overwrite=cohort.resume)
    first = cohort.members[0]
    train = first.config.train
    complete = covers_all_epochs(loaded, train.epochs)
    bag = None if complete else load_teacher_bag(first.bag)
    provenance = bag_provenance(first.bag) if bag is None else bag.provenance
    env_id = first.env_id_of_data(provenance)
    if complete:
        save_missing_policies(cohort, loaded, env_id)
        return
    envs = []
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
        desc = f"learn {first.algo} cohort of {len(cohort.members)}"
        initial = 0 if loaded is None else loaded.epoch
        with progress_bar(train.epochs, desc, show_progress, initial=initial) as bar:
            def on_epoch(m: int, record: EpochRecord, _evaluation: EvaluationResult) -> None:
                if m == len(cohort.members) - 1:
                    bar(record)

            execute_cohort(cohort, InProcessCohortData(teacher, schedules), [env for env, _ in envs],
                           [test for _, test in envs], teacher_provenance=bag.provenance, on_epoch=on_epoch,
                           resume=loaded)
    finally:
        for env, test_env in envs:
            env.close()
            test_env.close()
