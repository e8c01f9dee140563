"""Checkpoints of cohorts: every member's state in one file, so a killed cohort resumes exactly.

A cohort's checkpoint lives in the cohort's own directory, COHORT/checkpoint/, not in its
members' directories: one file for all members is replaced in one rename, so a kill at
any moment leaves every member at the previous checkpoint or every member at the new
one, never members at different epochs.

* `state.pt`: the cohort's identity (`cohort_identity`: algorithm, shared settings and
  each member's name, curriculum and seed), the epoch, the agent's state
  (`dcur_ros.algos.agent.MemberAgent.state_dict`: the members' stacked networks, targets and
  optimizers and their torch generators, the layout of a single run's, a cohort of one),
  and the loop's state (`dcur_ros.learn.CohortState` without its buffers: each
  member's numpy Generator state, test environment, and with online steps its online
  environment, episode in progress and observation), with how many rows of each
  member's buffer it covers. Written with `save_atomically` (temporary file, fsync,
  rename), as a single run's.
* `buffer_m<i>.f32`: member i's own online buffer (only with --online > 0), a
  `BufferFile` as a single student's `buffer.f32`: appended with the new rows only,
  synced before `state.pt` is replaced; rows past the checkpoint's count are ignored
  and cut off when the cohort continues.

What the members' directories keep is their run files: on resuming, each member's
progress.csv and test_returns.csv keep the rows up to the checkpoint's epoch
(`reopen_runlog`, through `dcur_ros.launch.training.epoch_logger`) and continue.

`load_cohort_checkpoint(cohort)` reads the checkpoint and refuses, in one line, one
written by another cohort (other members, other settings). `checkpoint_matches` tells
the sweep the same without loading the networks (the checkpoint's header, its tensors
left on disk), so that an interrupted cohort is continued only by that very cohort and
any other starts clean.

Over ROS the student node hosting the cohort writes and loads the very same checkpoint
(`CohortCheckpointer`, `load_cohort_checkpoint`). Member i's simulator node is restored from
`restore_m<i>.json` (its online and test environments' states, the format of a single
student's restore.json), which `write_member_restore_files` extracts from the checkpoint.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

from dcur_ros.config import to_dict
from dcur_ros.envstate import EnvState
from dcur_ros.errors import DcurError
from dcur_ros.results.resume import (
    BUFFER_FILE,
    CHECKPOINT_DIR,
    FORMAT,
    RESTORE_FILE,
    STATE_FILE,
    BufferFile,
    Loaded,
    buffer_dims,
    checkpoint_path,
    read_buffer_file,
    read_payload,
    save_atomically,
    write_env_states,
)
from dcur_ros.run import LearnCohort

if TYPE_CHECKING:
    from dcur_ros.algos import Agent
    from dcur_ros.learn import CohortState
    from dcur_ros.run import LearnCohort

KIND = "cohort"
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


def cohort_identity(cohort: LearnCohort) -> dict[str, Any]:
    """What makes a checkpoint this cohort's: its members and everything they share, as JSON data.

    Not the paths (a sweep directory may be moved), how the cohort runs (device, namespace,
    overwrite, TensorBoard files) nor how often it is checkpointed.
    """
    import dataclasses

    first = cohort.members[0]
    config = dataclasses.replace(first.config, train=dataclasses.replace(first.config.train, seed=0))
    shared = {"env_id": first.env_id, "online_percent": first.online_percent, **to_dict(config)}
    members = [{"name": m.out.name, "curriculum": m.curriculum.spec, "seed": m.seed} for m in cohort.members]
    # Through JSON, so that an identity read back from a checkpoint compares equal to a fresh one.
    return json.loads(json.dumps({"shared": shared, "members": members}))


def _describe(identity: dict[str, Any]) -> str:
    return ", ".join(m["name"] for m in identity.get("members", [])) or "none"


def _difference(found: dict[str, Any], expected: dict[str, Any]) -> str:
    if found.get("members") != expected.get("members"):
        return f"its members are {_describe(found)}, this cohort's {_describe(expected)}"
    old, new = found.get("shared", {}), expected.get("shared", {})
    keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    if keys and isinstance(old.get(keys[0]), dict) and isinstance(new.get(keys[0]), dict):
        inner = sorted(k for k in set(old[keys[0]]) | set(new[keys[0]])
                       if old[keys[0]].get(k) != new[keys[0]].get(k))
        keys[0] = f"{keys[0]}.{inner[0]}" if inner else keys[0]
    return f"its settings differ ({keys[0] if keys else 'format'})"


def clear_checkpoint(out: Path) -> None:
    """Remove what an earlier cohort left in OUT/checkpoint (a fresh cohort must not continue it)."""
    directory = Path(out) / CHECKPOINT_DIR
    if not directory.is_dir():
        return
    checkpoint_path(out).unlink(missing_ok=True)  # first: without it, nothing here is a checkpoint
    for stale in (*directory.glob("buffer*.f32"), *directory.glob("restore*.json")):
        stale.unlink()


class CohortCheckpointer:
    """The `checkpoint` callback of `run_students` for a cohort, writing the cohort's OUT/checkpoint.

    `start` is the checkpoint the cohort resumed from (its buffer rows are on disk already);
    without one, whatever an earlier cohort left in OUT/checkpoint is removed first.
    """

    def __init__(self, cohort: LearnCohort, agent: Agent, start: Loaded | None = None) -> None:
        self.directory = Path(cohort.out) / CHECKPOINT_DIR
        self.agent = agent
        self.identity = cohort_identity(cohort)
        if start is None:
            clear_checkpoint(cohort.out)
        self.directory.mkdir(parents=True, exist_ok=True)
        resumed = None if start is None else start.loop.students
        self.buffer_files = [BufferFile(member_buffer_file(self.directory, m),
                                        None if resumed is None else resumed[m])
                             for m in range(len(cohort.members))]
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
        payload = {"format": FORMAT, "kind": KIND, "epoch": int(state.epoch), "identity": self.identity,
                   # The agent as it was at the epoch's end (with concurrent evaluation training has gone on).
                   "agent": self.agent.state_dict() if state.agent_state is None else state.agent_state,
                   "loop": loop, "buffer_rows": rows,
                   "buffer_dims": [buffer_dims(s) for s in students]}
        save_atomically(self.directory / STATE_FILE, payload)
        self.saved.append(int(state.epoch))


def load_cohort_checkpoint(cohort: LearnCohort) -> Loaded | None:
    """The checkpoint in COHORT/checkpoint (None when there is none).

    DcurError (one line) when it is unreadable, not a cohort's, or another cohort's.
    """
    from dcur_ros.learn import CohortState  # torch; the sweep reads checkpoint headers without it

    path = checkpoint_path(cohort.out)
    if not path.exists():
        return None
    payload = read_payload(path, KIND)
    expected = cohort_identity(cohort)
    found = payload.get("identity") or {}
    if found != expected:
        raise DcurError(f"{path} is the checkpoint of another cohort: {_difference(found, expected)}")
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
        return {"kind": payload.get("kind"), "epoch": int(payload["epoch"]),
                "identity": payload.get("identity")}
    except Exception:  # a damaged or foreign file
        return None


def checkpoint_matches(cohort: LearnCohort, directory: Path | None = None) -> bool:
    """Whether DIRECTORY (default: the cohort's) holds a checkpoint that `cohort` can continue.

    In-process or over ROS alike: both write and continue the same checkpoint.
    """
    header = _header(Path(cohort.out if directory is None else directory))
    return header is not None and header["kind"] == KIND and header["identity"] == cohort_identity(cohort)


def checkpoint_epoch(directory: Path) -> int | None:
    """The epoch of the checkpoint in DIRECTORY/checkpoint (None: none, or unreadable)."""
    header = _header(directory)
    return None if header is None else header["epoch"]
