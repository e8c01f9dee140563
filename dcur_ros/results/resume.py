"""Checkpoints of teachers, what students' share with them, and what a resumed run needs to continue.

A teacher's checkpoint lives in OUT/checkpoint/:

* `state.pt`: the agent's state dict (networks, targets, optimizers, torch streams), the loop's state
  (`dcur_ros.teach.TeacherState` without its buffer: numpy Generator state, counters, the episode
  in progress, both environments' `EnvState`), the number of buffer rows it covers and the bag's
  position (transitions, episodes, evaluations). Written to a temporary file, synced, then
  renamed: a kill at any moment leaves the previous checkpoint or the new one, never half of one.
* `buffer.f32`: the teacher's replay buffer as float32 rows, appended at each checkpoint with
  only the rows that are new (the buffer never wraps), synced before `state.pt` is replaced.
  Rows past the checkpoint's count (a later checkpoint that died half-way) are ignored and cut
  off when the run continues.

A student's checkpoint, a single run's as a cohort's (a cohort of one), is
`dcur_ros.results.student_checkpoint`'s; it shares the atomic write (`save_atomically`), the buffer
file (`BufferFile`), the header checks (`read_payload`) and the restore files with this one.

`prepare_bag` brings the teacher's bag back to the checkpoint (recovering it first if its writer
died); `reopen_runlog` keeps the CSV rows up to the checkpoint's epoch and continues them.
Over ROS a single run's simulator is restored from `RESTORE_FILE` (its environments' states),
which `write_restore_file` extracts from the checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from dcur_ros.atomic_file import replacing, write_json
from dcur_ros.bag.recover import truncate_bag
from dcur_ros.envstate import EnvState
from dcur_ros.errors import DcurError, one_line
from dcur_ros.results.runlog import RunLog, read_progress, read_test_returns

if TYPE_CHECKING:  # torch is imported only where a checkpoint is written or read
    from dcur_ros.buffers import ReplayBuffer
    from dcur_ros.teach import TeacherState

CHECKPOINT_DIR = "checkpoint"
STATE_FILE = "state.pt"
BUFFER_FILE = "buffer.f32"
RESTORE_FILE = "restore.json"
TEACHER = "teacher"
STUDENTS = "students"
FORMATS = {TEACHER: 1, STUDENTS: 2}
"""The layout of each kind of checkpoint; one of another format is refused, never misread."""
RETIRED_KINDS = ("student", "cohort")
"""The students' checkpoints of format 1, before a single student's was a cohort of one's."""


def _row_width(obs_dim: int, act_dim: int) -> int:
    return 2 * obs_dim + act_dim + 2


def _buffer_rows(buffer: ReplayBuffer, start: int, stop: int) -> np.ndarray:
    rows = slice(start, stop)
    return np.concatenate([buffer.obs_buf[rows], buffer.act_buf[rows], buffer.rew_buf[rows, None],
                           buffer.obs2_buf[rows], buffer.done_buf[rows, None]], axis=1).astype(np.float32)


def _check_unwrapped(buffer: ReplayBuffer) -> None:
    if buffer.ptr != buffer.size % buffer.capacity:
        raise DcurError("a replay buffer that has wrapped around cannot be checkpointed incrementally")


def buffer_dims(buffer: ReplayBuffer | None) -> list[int] | None:
    """What a checkpoint records to rebuild `buffer` (`read_buffer_file`): obs_dim, act_dim, capacity."""
    return None if buffer is None else [buffer.obs_dim, buffer.act_dim, buffer.capacity]


def save_atomically(path: Path, payload: Mapping[str, Any]) -> None:
    """torch.save `payload` to `path` so that a kill at any moment leaves the old file or the new one.

    `dcur_ros.atomic_file.replacing`, durable: synced, renamed over `path`, the directory synced.
    """
    import torch

    with replacing(path, durable=True) as handle:
        torch.save(dict(payload), handle)


class BufferFile:
    """A replay buffer's rows on disk, float32, appended at each checkpoint with only the new rows.

    The buffers checkpointed here only ever append (they never wrap), so rows on disk
    never change; a checkpoint records how many rows it covers. `resumed` is the buffer
    of the checkpoint a run continues from: rows past it (a later checkpoint that died
    half-way) are cut off now, before new ones are appended.
    """

    def __init__(self, path: Path, resumed: ReplayBuffer | None = None) -> None:
        self.path = Path(path)
        self.rows_on_disk = 0
        if resumed is not None and self.path.exists():
            self.rows_on_disk = resumed.size
            with self.path.open("r+b") as handle:
                handle.truncate(resumed.size * _row_width(resumed.obs_dim, resumed.act_dim) * 4)

    def append(self, buffer: ReplayBuffer) -> int:
        """Write (and sync) the rows of `buffer` not on disk yet; returns the rows the file covers."""
        _check_unwrapped(buffer)
        rows = buffer.size
        if rows > self.rows_on_disk:
            with self.path.open("ab") as handle:
                handle.write(_buffer_rows(buffer, self.rows_on_disk, rows).tobytes())
                handle.flush()
                os.fsync(handle.fileno())
            self.rows_on_disk = rows
        return rows


@dataclass
class Loaded:
    """A checkpoint read back: its kind, epoch, agent state, loop state (buffer included) and extras."""

    kind: str
    epoch: int
    agent_state: dict[str, Any]
    loop: Any
    """A `TeacherState` or a students' `CohortState` (a single student's: a cohort of one), buffers filled."""
    bag: dict[str, int]
    """A teacher's: the transitions, episodes and evaluations the bag holds at the checkpoint."""
    path: Path


def covers_all_epochs(loaded: Loaded | None, epochs: int) -> bool:
    """Whether `loaded` (or no checkpoint: None) is of the last of `epochs` epochs: nothing left to train."""
    return loaded is not None and loaded.epoch >= epochs


class TeacherCheckpointer:
    """The `checkpoint` callback of the teacher loop, writing OUT/checkpoint.

    `before(state)` runs first (over ROS: wait until the logger has the checkpoint's
    messages on disk). The agent saved is `state.agent_state` when the loop set it (the
    agent at the epoch's end, as its evaluation's snapshot holds it), else `agent` now.
    `start` is the checkpoint the run resumed from (its buffer rows are on disk already).
    """

    def __init__(self, out: Path, agent: Any, *, before: Callable[[Any], None] | None = None,
                 start: Loaded | None = None) -> None:
        self.directory = Path(out) / CHECKPOINT_DIR
        self.agent = agent
        self.before = before
        self.directory.mkdir(parents=True, exist_ok=True)
        self.saved: list[int] = []
        if start is None:
            # A fresh run: whatever an earlier run left here is not its checkpoint.
            for name in (STATE_FILE, BUFFER_FILE, RESTORE_FILE):
                (self.directory / name).unlink(missing_ok=True)
        self.buffer_file = BufferFile(self.directory / BUFFER_FILE,
                                      None if start is None else start.loop.buffer)

    def __call__(self, state: TeacherState) -> None:
        if self.before is not None:
            self.before(state)
        rows = self.buffer_file.append(state.buffer)
        loop = {f.name: getattr(state, f.name) for f in dataclasses.fields(state)
                if f.name not in ("buffer", "agent_state")}
        for key in ("train_env", "test_env"):
            loop[key] = loop[key].to_dict()
        # The loop hands over the agent as it was at the epoch's end (training may have gone on).
        agent_state = self.agent.state_dict() if state.agent_state is None else state.agent_state
        payload = {"format": FORMATS[TEACHER], "kind": TEACHER, "epoch": int(state.epoch),
                   "agent": agent_state, "loop": loop, "buffer_rows": rows,
                   "buffer_dims": buffer_dims(state.buffer),
                   "bag": {"transitions": int(state.env_steps), "episodes": int(state.episodes),
                           "evaluations": int(state.epoch)}}
        save_atomically(self.directory / STATE_FILE, payload)
        self.saved.append(int(state.epoch))


def checkpoint_path(out: Path) -> Path:
    return Path(out) / CHECKPOINT_DIR / STATE_FILE


def read_payload(path: Path, kind: str) -> dict[str, Any]:
    """The payload of the checkpoint file `path`, checked to be a `kind` checkpoint (DcurError if not)."""
    import torch

    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # a foreign or damaged file: say so in one line
        raise DcurError(f"cannot read checkpoint {path}: {one_line(exc, max_chars=200)}") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("format"), int):
        raise DcurError(f"{path} is not a dcur checkpoint")
    found = payload.get("kind")
    if found in RETIRED_KINDS and kind == STUDENTS:
        raise DcurError(f"{path} was written by an older checkpoint format (a {found}'s, format "
                        f"{payload['format']}, before a single student's checkpoint was a cohort of one's); "
                        "it cannot be resumed, start the run again")
    if found != kind:
        raise DcurError(f"{path} is a {found} checkpoint, not a {kind}'s")
    if payload["format"] != FORMATS[kind]:
        raise DcurError(f"{path} is a {kind} checkpoint of format {payload['format']}; this dcur-ros reads "
                        f"format {FORMATS[kind]}: it cannot be resumed, start the run again")
    from dcur_ros.algos.agent import AGENT_FORMAT  # torch

    agent = payload.get("agent")
    if not isinstance(agent, dict) or agent.get("format") != AGENT_FORMAT:
        raise DcurError(f"{path} was written by dcur-ros before TD3, SAC and BCQ had one implementation over "
                        f"a member axis; it cannot be resumed, start the run again")
    return payload


def load_teacher_checkpoint(out: Path) -> Loaded | None:
    """The teacher's checkpoint in OUT/checkpoint (None when there is none); DcurError if unreadable."""
    from dcur_ros.teach import TeacherState  # torch

    path = checkpoint_path(out)
    if not path.exists():
        return None
    payload = read_payload(path, TEACHER)
    loop = dict(payload["loop"])
    for key in ("train_env", "test_env"):
        loop[key] = EnvState.from_dict(loop[key])
    buffer = read_buffer_file(path.parent / BUFFER_FILE, payload.get("buffer_dims"),
                              int(payload.get("buffer_rows") or 0))
    return Loaded(kind=TEACHER, epoch=int(payload["epoch"]), agent_state=payload["agent"],
                  loop=TeacherState(buffer=buffer, **loop), bag=dict(payload.get("bag") or {}), path=path)


def read_buffer_file(file: Path, dims: list[int] | None, rows: int) -> ReplayBuffer | None:
    """The first `rows` rows of a `BufferFile` as a ReplayBuffer of `dims` (`buffer_dims`); None for None."""
    from dcur_ros.buffers import ReplayBuffer  # torch

    if dims is None:
        return None
    obs_dim, act_dim, capacity = (int(x) for x in dims)
    width = _row_width(obs_dim, act_dim)
    count = rows * width
    try:
        data = np.fromfile(file, dtype=np.float32, count=count) if rows else np.empty(0, np.float32)
    except OSError as exc:
        raise DcurError(f"cannot read {file}: {exc}") from None
    if data.size != count:
        raise DcurError(f"{file} holds {data.size // width} buffer rows, the checkpoint needs {rows}")
    table = data.reshape(rows, width)
    buffer = ReplayBuffer(obs_dim, act_dim, capacity)
    columns = np.cumsum([0, obs_dim, act_dim, 1, obs_dim, 1])
    buffer.obs_buf[:rows] = table[:, columns[0]:columns[1]]
    buffer.act_buf[:rows] = table[:, columns[1]:columns[2]]
    buffer.rew_buf[:rows] = table[:, columns[2]]
    buffer.obs2_buf[:rows] = table[:, columns[3]:columns[4]]
    buffer.done_buf[:rows] = table[:, columns[4]]
    buffer.size = rows
    buffer.ptr = rows % capacity
    return buffer


def write_restore_file(out: Path, loaded: Loaded) -> Path:
    """OUT/checkpoint/restore.json: a teacher's training and test environment states, for its simulator
    node to restore (students': `dcur_ros.results.student_checkpoint.write_member_restore_files`)."""
    if loaded.kind != TEACHER:
        raise DcurError(f"{loaded.path} is a students' checkpoint: their simulators restore from "
                        "restore_m<i>.json files")
    path = Path(out) / CHECKPOINT_DIR / RESTORE_FILE
    return write_env_states(path, loaded.epoch, loaded.loop.train_env, loaded.loop.test_env)


def write_env_states(path: Path, epoch: int, train: EnvState | None, test: EnvState) -> Path:
    """PATH: a simulator's training (or None) and test environment states, for `read_restore_file`."""
    document = {"epoch": int(epoch), "train": None if train is None else train.to_dict(),
                "eval": test.to_dict()}
    return write_json(path, document)


def read_restore_file(path: Path | str) -> tuple[EnvState | None, EnvState]:
    """(training env state or None, test env state) from a `write_restore_file` file."""
    path = Path(path)
    try:
        document = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DcurError(f"cannot read restore file {path}: {exc}") from None
    train = document.get("train")
    return (None if train is None else EnvState.from_dict(train)), EnvState.from_dict(document["eval"])


def prepare_bag(bag: Path, loaded: Loaded | None) -> None:
    """Bring a teacher's bag to the checkpoint: recover it if needed, drop what came after."""
    if loaded is None:
        return
    counts = loaded.bag
    if not Path(bag).exists():
        raise DcurError(f"bag {bag} is missing; the checkpoint of epoch {loaded.epoch} needs it")
    truncate_bag(bag, counts["transitions"], counts["episodes"], counts["evaluations"])


def reopen_runlog(out: Path, document: Mapping[str, Any], epoch: int, board: Any = None) -> Any:
    """The run log of a resumed run: progress.csv and test_returns.csv keep epochs 1..`epoch`.

    The kept rows are written again in order (to `board`, a TensorBoard log, too); the
    run then appends its next epochs as usual.
    """
    from dcur_ros.evaluation.episodes import EpochRecord  # torch

    out = Path(out)
    rows = read_progress(out) if (out / "progress.csv").exists() else []
    rows = [row for row in rows if int(row["epoch"]) <= epoch]
    if len(rows) != epoch:
        raise DcurError(f"{out / 'progress.csv'} has {len(rows)} of the {epoch} epochs the checkpoint "
                        "covers; cannot resume")
    tests: dict[int, list[tuple[float, int]]] = {}
    if (out / "test_returns.csv").exists():
        epochs, returns, lengths = read_test_returns(out)
        for e, r, n in zip(epochs.tolist(), returns.tolist(), lengths.tolist(), strict=True):
            if e <= epoch:
                tests.setdefault(int(e), []).append((float(r), int(n)))
    runlog = RunLog(out, dict(document), overwrite=True)
    fields = [f.name for f in dataclasses.fields(EpochRecord)]
    for row in rows:
        runlog.write(row)
        episodes = tests.get(int(row["epoch"]), [])
        runlog.write_test_episodes(int(row["epoch"]), [r for r, _ in episodes], [n for _, n in episodes])
        if board is not None and set(fields) <= set(row):
            board.write_epoch(EpochRecord(**{name: row[name] for name in fields}))
    return runlog
