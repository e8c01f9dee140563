"""Checkpoints of students: one format, a cohort's, and a single student's is a cohort of one's.

The checkpoint of M >= 1 students trained in one loop (`dcur_ros.learn.run_students`) lives in
the run's directory, OUT/checkpoint/ (a cohort's: the cohort's own directory, not its members'):
one file for all members is replaced in one rename, so a kill at any moment leaves every member
at the previous checkpoint or every member at the new one, never members at different epochs.

* `state.pt`: the checkpoint's identity (`cohort_identity`: what defines each member's result,
  derived from the run's field declarations), the epoch, the agent's state
  (`dcur_ros.algos.agent.MemberAgent.state_dict`: the members' stacked networks, targets and
  optimizers and their torch generators), and the loop's state (`dcur_ros.learn.CohortState`
  without its buffers: each member's numpy Generator state, test environment, and with online
  steps its online environment, episode in progress and observation), with how many rows of
  each member's buffer it covers. Written with `save_atomically` (temporary file, fsync,
  rename), as a teacher's.
* `buffer_m<i>.f32`: member i's own online buffer (only with --online > 0), a `BufferFile`:
  appended with the new rows only, synced before `state.pt` is replaced; rows past the
  checkpoint's count are ignored and cut off when the run continues.

What the members' directories keep is their run files: on resuming, each member's
progress.csv and test_returns.csv keep the rows up to the checkpoint's epoch
(`reopen_runlog`, through `dcur_ros.launch.training.epoch_logger`) and continue.

`load_student_checkpoint(out, members)` reads the checkpoint and refuses, in one line, one
written by other students (other members, other settings) or in an older format.
`checkpoint_matches` tells the sweep the same without loading the networks (the checkpoint's
header, its tensors left on disk), so that an interrupted cohort is continued only by that
very cohort and any other starts clean.

Over ROS the student node writes and loads the very same checkpoint. Member i's simulator
node (a single student's: member 0's) is restored from `restore_m<i>.json`
(`write_member_restore_files`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dcur_ros.envstate import EnvState
from dcur_ros.errors import DcurError
from dcur_ros.grid import member_name
from dcur_ros.results.resume import (
    BUFFER_FILE,
    CHECKPOINT_DIR,
    FORMATS,
    RESTORE_FILE,
    STATE_FILE,
    STUDENTS,
    BufferFile,
    Loaded,
    buffer_dims,
    checkpoint_path,
    read_buffer_file,
    read_payload,
    save_atomically,
    write_env_states,
)
from dcur_ros.run import LearnCohort, LearnRun, run_identity

if TYPE_CHECKING:
    from dcur_ros.algos import Agent
    from dcur_ros.learn import CohortState

KIND = STUDENTS
COHORT_FILE = "cohort.json"
"""In a cohort's directory: the cohort's description (`LearnCohort.to_dict`)."""


def member_buffer_file(directory: Path, m: int) -> Path:
    """Member m's online buffer in the checkpoint directory: buffer_m<m>.f32."""
    return Path(directory) / BUFFER_FILE.replace(".", f"_m{m}.", 1)


def member_restore_file(directory: Path, m: int) -> Path:
    """Member m's restore file for its simulator node in the checkpoint directory: restore_m<m>.json."""
    return Path(directory) / RESTORE_FILE.replace(".", f"_m{m}.", 1)


def write_member_restore_files(out: Path, loaded: Loaded) -> list[Path]:
    """OUT/checkpoint/restore_m<i>.json: member i's online (if any) and test environment states.

    What member i's simulator node restores (`dcur_ros.results.resume.read_restore_file`)
    before a ROS cohort continues `loaded`.
    """
    loop = loaded.loop
    directory = Path(out) / CHECKPOINT_DIR
    return [write_env_states(member_restore_file(directory, m), loaded.epoch,
                             None if loop.online_envs is None else loop.online_envs[m], test)
            for m, test in enumerate(loop.test_envs)]


def cohort_identity(members: Sequence[LearnRun]) -> dict[str, Any]:
    """What makes a checkpoint these students': each member's entries that define its result, as JSON data.

    Derived from the fields' roles (`dcur_ros.run.run_identity`): bookkeeping (where a run
    writes and finds its bag, how it runs, how often it is checkpointed) is left out, and so is
    the environment (the bag's).
    """
    # env_id: a student's environment is its bag's (checked when it starts), and the same run
    # names it when rebuilt from config.json but may leave it to the bag in a sweep's file.
    entries = [{key: value for key, value in run_identity(member.to_dict()).items() if key != "env_id"}
               for member in members]
    # Through JSON, so that an identity read back from a checkpoint compares equal to a fresh one.
    return json.loads(json.dumps({"members": entries}))


def _describe(identity: dict[str, Any]) -> str:
    try:
        names = [member_name(m["curriculum"], m["train"]["seed"]) for m in identity["members"]]
    except (KeyError, TypeError, DcurError):
        return "unknown"
    return ", ".join(names) or "none"


def _difference(found: Any, expected: dict[str, Any], what: str) -> str:
    found = found if isinstance(found, dict) else {}
    if _describe(found) != _describe(expected):
        return f"its members are {_describe(found)}, this {what}'s {_describe(expected)}"
    for old, new in zip(found["members"], expected["members"], strict=True):
        keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if keys:
            key = keys[0]
            if isinstance(old.get(key), dict) and isinstance(new.get(key), dict):
                inner = sorted(k for k in set(old[key]) | set(new[key]) if old[key].get(k) != new[key].get(k))
                key = f"{key}.{inner[0]}"
            return f"its settings differ ({key})"
    return "its settings differ"


def clear_checkpoint(out: Path) -> None:
    """Remove what an earlier run left in OUT/checkpoint (a fresh run must not continue it)."""
    directory = Path(out) / CHECKPOINT_DIR
    if not directory.is_dir():
        return
    checkpoint_path(out).unlink(missing_ok=True)  # first: without it, nothing here is a checkpoint
    for stale in (*directory.glob("buffer*.f32"), *directory.glob("restore*.json")):
        stale.unlink()


class StudentCheckpointer:
    """The `checkpoint` callback of `run_students`, writing OUT/checkpoint for `members` (one: a single run).

    `start` is the checkpoint the run resumed from (its buffer rows are on disk already);
    without one, whatever an earlier run left in OUT/checkpoint is removed first.
    """

    def __init__(self, out: Path, members: Sequence[LearnRun], agent: Agent,
                 start: Loaded | None = None) -> None:
        self.directory = Path(out) / CHECKPOINT_DIR
        self.agent = agent
        self.identity = cohort_identity(members)
        if start is None:
            clear_checkpoint(out)
        self.directory.mkdir(parents=True, exist_ok=True)
        resumed = None if start is None else start.loop.students
        self.buffer_files = [BufferFile(member_buffer_file(self.directory, m),
                                        None if resumed is None else resumed[m])
                             for m in range(len(members))]
        self.saved: list[int] = []

    def __call__(self, state: CohortState) -> None:
        students = state.students or [None] * len(self.buffer_files)
        rows = [0 if student is None else file.append(student)
                for file, student in zip(self.buffer_files, students, strict=True)]
        loop = {"rng_states": state.rng_states, "elapsed_s": float(state.elapsed_s),
                "test_envs": [env.to_dict() for env in state.test_envs],
                "online_envs": None if state.online_envs is None
                else [env.to_dict() for env in state.online_envs],
                "observations": state.observations, "ep_rets": state.ep_rets, "ep_lens": state.ep_lens}
        payload = {"format": FORMATS[KIND], "kind": KIND, "epoch": int(state.epoch),
                   "identity": self.identity,
                   # The agent as it was at the epoch's end (with concurrent evaluation training has gone on).
                   "agent": self.agent.state_dict() if state.agent_state is None else state.agent_state,
                   "loop": loop, "buffer_rows": rows,
                   "buffer_dims": [buffer_dims(s) for s in students]}
        save_atomically(self.directory / STATE_FILE, payload)
        self.saved.append(int(state.epoch))


def load_student_checkpoint(out: Path, members: Sequence[LearnRun]) -> Loaded | None:
    """The checkpoint of `members` (one: a single run) in OUT/checkpoint (None when there is none).

    DcurError (one line) when it is unreadable, not a students', of an older format, or other students'.
    """
    from dcur_ros.learn import CohortState  # torch; the sweep reads checkpoint headers without it

    path = checkpoint_path(out)
    if not path.exists():
        return None
    payload = read_payload(path, KIND)
    expected = cohort_identity(members)
    found = payload.get("identity")
    if found != expected:
        what = "run" if len(members) == 1 else "cohort"
        raise DcurError(f"{path} is the checkpoint of another {what}: {_difference(found, expected, what)}")
    loop = dict(payload["loop"])
    students = [read_buffer_file(member_buffer_file(path.parent, m), dims, rows)
                for m, (dims, rows) in enumerate(zip(payload["buffer_dims"], payload["buffer_rows"],
                                                     strict=True))]
    online = loop["online_envs"] is not None
    state = CohortState(
        epoch=int(payload["epoch"]), rng_states=list(loop["rng_states"]), elapsed_s=float(loop["elapsed_s"]),
        test_envs=[EnvState.from_dict(e) for e in loop["test_envs"]],
        students=students if online else None,
        online_envs=[EnvState.from_dict(e) for e in loop["online_envs"]] if online else None,
        observations=loop["observations"], ep_rets=loop["ep_rets"], ep_lens=loop["ep_lens"])
    return Loaded(kind=KIND, epoch=state.epoch, agent_state=payload["agent"], loop=state, bag={}, path=path)


def recorded_cohort(directory: Path) -> LearnCohort | None:
    """The cohort described by DIRECTORY/cohort.json (None when there is none or it is unreadable)."""
    try:
        return LearnCohort.from_dict(json.loads((Path(directory) / COHORT_FILE).read_text()))
    except (OSError, ValueError, DcurError):
        return None


def _header(directory: Path) -> dict[str, Any] | None:
    """Kind, epoch and identity of the checkpoint in DIRECTORY/checkpoint, its tensors left on disk.

    None when there is none or it cannot be read (resuming then says why).
    """
    path = checkpoint_path(directory)
    if not path.exists():
        return None
    import torch  # only now: a sweep's dry run with no checkpoint never loads it

    try:
        # mmap: the tensors (the members' networks) stay on disk; only the small rest is read.
        payload = torch.load(path, map_location="cpu", weights_only=False, mmap=True)
        return {"kind": payload.get("kind"), "format": payload.get("format"), "epoch": int(payload["epoch"]),
                "identity": payload.get("identity")}
    except Exception:  # a damaged or foreign file
        return None


def checkpoint_mismatch(cohort: LearnCohort, directory: Path | None = None) -> str | None:
    """Why `cohort` cannot continue the checkpoint in DIRECTORY (default: the cohort's); None if it can.

    In-process or over ROS alike: both write and continue the same checkpoint.
    """
    directory = Path(cohort.out if directory is None else directory)
    if not checkpoint_path(directory).exists():
        return "there is no checkpoint"
    header = _header(directory)
    if header is None:
        return "its checkpoint cannot be read"
    if (header["kind"], header["format"]) != (KIND, FORMATS[KIND]):
        return (f"its checkpoint has kind {header['kind']!r} and format {header['format']}, and this "
                f"dcur-ros continues kind {KIND!r}, format {FORMATS[KIND]}")
    if header["identity"] != cohort_identity(cohort.members):
        return f"its checkpoint is of other students ({_describe(header['identity'])})"
    return None


def checkpoint_matches(cohort: LearnCohort, directory: Path | None = None) -> bool:
    """Whether DIRECTORY (default: the cohort's) holds a checkpoint that `cohort` can continue."""
    return checkpoint_mismatch(cohort, directory) is None


def checkpoint_epoch(directory: Path) -> int | None:
    """The epoch of the checkpoint in DIRECTORY/checkpoint (None: none, or unreadable)."""
    header = _header(directory)
    return None if header is None else header["epoch"]
