"""Where a run or a cohort starts: fresh directories, or its checkpoint loaded (the one place),
what resuming does said, and a complete run's last steps redone.

Torch-free until a checkpoint is there to load: the launcher of a run over ROS only
supervises its nodes and should not pay for torch in a process that never computes.
"""

from __future__ import annotations

from dataclasses import dataclass

from dcur_ros.atomic_file import write_json
from dcur_ros.bag.reader import read_provenance
from dcur_ros.results.resume import Loaded, covers_all_epochs, load_teacher_checkpoint, prepare_bag
from dcur_ros.results.runlog import read_config
from dcur_ros.results.student_checkpoint import COHORT_FILE, clear_checkpoint, load_student_checkpoint
from dcur_ros.run import LearnCohort, LearnRun, TeachRun, prepare_out_dir
from dcur_ros.transitions import EnvSpec


def resume_checkpoint(run: TeachRun) -> Loaded | None:
    """The checkpoint a teacher with `resume` continues from (None: none yet, start again)."""
    if not run.resume:
        return None
    loaded = load_teacher_checkpoint(run.out)
    announce_resume(f"dcur {run.command}", "run", run.out, loaded, run.config.train.epochs)
    return loaded


@dataclass(frozen=True)
class Start:
    """Where a teacher or a cohort starts (`start_run`, `start_cohort`)."""

    loaded: Loaded | None
    """The checkpoint it continues from; None: from its first epoch."""
    done: bool
    """The checkpoint covers every epoch and the last steps are redone: nothing is left to run."""


def start_run(run: TeachRun, planning: bool = False) -> Start:
    """Load the checkpoint the teacher `run` resumes from, or check that its directory may be written.

    With `planning` (its nodes only described, none started) no checkpoint is read.
    """
    loaded = None if planning else resume_checkpoint(run)
    if covers_all_epochs(loaded, run.config.train.epochs):
        finish_complete_run(run, loaded)
        return Start(loaded, done=True)
    if loaded is None:
        prepare_out_dir(run.out, run.overwrite or run.resume)
    return Start(loaded, done=False)


def start_cohort(cohort: LearnCohort, planning: bool = False) -> Start:
    """Load the checkpoint `cohort` (a single student: a cohort of one) resumes from, or check and
    prepare its directories.

    With `planning` (its nodes only described, none started) no checkpoint is read and no
    directory is touched.
    """
    if planning:
        return Start(None, done=False)
    loaded = resume_cohort_checkpoint(cohort)
    if covers_all_epochs(loaded, cohort.members[0].config.train.epochs):
        save_missing_policies(cohort, loaded)
        return Start(loaded, done=True)
    if loaded is None:
        prepare_cohort_dirs(cohort, overwrite=cohort.resume)
    return Start(loaded, done=False)


def resume_cohort_checkpoint(cohort: LearnCohort) -> Loaded | None:
    """The checkpoint a cohort with `resume` continues from (None: none yet, start again)."""
    if not cohort.resume:
        return None
    loaded = load_student_checkpoint(cohort.out, cohort.members)
    announce_resume("dcur learn", "run" if cohort.single else "cohort", cohort.out, loaded,
                    cohort.members[0].config.train.epochs)
    return loaded


def prepare_cohort_dirs(cohort: LearnCohort, overwrite: bool = False) -> None:
    """Refuse to write over the cohort's or a member's directory with files, unless `overwrite`.

    A cohort starting afresh also removes any checkpoint an earlier cohort left in its directory.
    """
    overwrite = overwrite or cohort.overwrite
    prepare_out_dir(cohort.out, overwrite)
    for member in cohort.members:
        if not member.out.resolve().is_relative_to(cohort.out.resolve()):
            prepare_out_dir(member.out, overwrite or member.overwrite)
    clear_checkpoint(cohort.out)


def write_cohort_file(cohort: LearnCohort) -> None:
    """COHORT/cohort.json, what a sweep resumes an interrupted cohort from (a single run has none)."""
    if cohort.single:
        return
    cohort.out.mkdir(parents=True, exist_ok=True)
    write_json(cohort.out / COHORT_FILE, cohort.to_dict(), indent=2)


def announce_resume(command: str, what: str, out: object, loaded: Loaded | None, epochs: int) -> None:
    """Say what resuming `what` (a run, a cohort) in `out` from checkpoint `loaded` (or none) does."""
    if loaded is None:
        print(f"{command}: no checkpoint in {out}; starting the {what} again", flush=True)
    elif covers_all_epochs(loaded, epochs):
        print(f"{command}: {out} is complete ({loaded.epoch} epochs); nothing to resume", flush=True)
    else:
        print(f"{command}: resuming {out} after epoch {loaded.epoch}", flush=True)


def finish_complete_run(run: TeachRun, loaded: Loaded) -> None:
    """Redo what follows a teacher's last checkpoint: its bag closed, and policy.pt written.

    The bag is recovered and cut back to the checkpoint (a closed bag that ends there is
    left as it is). policy.pt, when missing, comes from the checkpoint's agent: the last
    checkpoint is written just before it, with the very agent it would have held.
    """
    # torch and gymnasium, only for a complete run (module docstring).
    from dcur_ros.algos import make_agent
    from dcur_ros.results.policy_file import POLICY_FILE, save_policy

    prepare_bag(run.bag_path, loaded)
    policy = run.out / POLICY_FILE
    if policy.exists():
        return
    spec = _trained_spec(run.env_id or str(read_config(run.out).get("env_id") or ""), run)
    agent = make_agent(run.algo, spec, run.config.algo, [run.seed])
    agent.load_state_dict(loaded.agent_state)
    save_policy(policy, agent, 0, run.config, spec)
    print(f"dcur {run.command}: wrote {policy} from the last checkpoint", flush=True)


def save_missing_policies(cohort: LearnCohort, loaded: Loaded) -> None:
    """A cohort whose last epoch is checkpointed: write the members' policy.pt if a kill prevented it.

    The final checkpoint is written just before the policies, so it holds exactly the agents
    they would have held.
    """
    # torch and gymnasium, only for a complete cohort (module docstring).
    from dcur_ros.algos import make_agent
    from dcur_ros.results.policy_file import POLICY_FILE, save_member_policies

    if all((member.out / POLICY_FILE).exists() for member in cohort.members):
        return
    first = cohort.members[0]
    env_id = first.env_id or str(read_config(first.out).get("env_id") or "") \
        or first.env_id_of_data(read_provenance(first.bag))
    spec = _trained_spec(env_id, first)
    agent = make_agent(first.algo, spec, first.config.algo, cohort.seeds)
    agent.load_state_dict(loaded.agent_state)
    save_member_policies(cohort.members, agent, spec)
    print(f"dcur learn: wrote the policy.pt of {cohort.out} from the last checkpoint", flush=True)


def _trained_spec(env_id: str, run: TeachRun | LearnRun) -> EnvSpec:
    """The spec `run` trained on: its environment as it made it."""
    from dcur_ros.sim import make_simulator

    env = make_simulator(env_id, run.seed, run.config.train.max_ep_len)
    try:
        return env.spec
    finally:
        env.close()
