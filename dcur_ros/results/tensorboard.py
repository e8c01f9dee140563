"""TensorBoard scalars of a run: the columns of progress.csv, one point per epoch, in OUT/tensorboard/.

Every run (teacher or student, in-process or over ROS: both call
`dcur_ros.launch.training`) writes them through `torch.utils.tensorboard.SummaryWriter`
unless it was started with `--no-tensorboard`. `tensorboard --logdir OUT` shows them.

Each epoch's `EpochRecord` becomes one scalar per column, at step = the epoch number,
tagged `<group>/<column>` (`test/test_return_mean`, `q/q1_mean`, `loss/loss_q`,
`curriculum/window_high`, `curriculum/overlap`, ...; `scalar_tag`). Values are stored
in double precision, so they equal progress.csv's. A column that does not apply is
left out rather than drawn as a flat line: NaN (no updates yet, overlap not measured)
and the teacher's -1 for the curriculum window and student buffer. The event file is
flushed after every epoch, so a run that dies leaves its curve up to its last epoch.
Logging draws no random numbers and touches no model, so it changes no result.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from types import TracebackType
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.evaluation.episodes import NOT_APPLICABLE

TENSORBOARD_DIR = "tensorboard"
"""Where a run's event files go inside its run directory."""
STEP_COLUMN = "epoch"

_GROUPS = {
    "env_steps": "steps", "gradient_steps": "steps",
    "test_return_mean": "test", "test_return_std": "test", "test_return_min": "test",
    "test_return_max": "test", "test_length_mean": "test",
    "q1_mean": "q", "q2_mean": "q",
    "loss_q": "loss", "loss_pi": "loss",
    "window_low": "curriculum", "window_high": "curriculum", "overlap": "curriculum",
    "student_buffer_size": "train", "train_return_mean": "train",
    "wall_time": "time",
}
_NOT_APPLICABLE_WHEN_NEGATIVE = {"window_low", "window_high", "student_buffer_size"}


def scalar_tag(column: str) -> str:
    """The TensorBoard tag of a progress.csv column: `<group>/<column>`."""
    return f"{_GROUPS.get(column, 'progress')}/{column}"


def epoch_scalars(record: Any) -> dict[str, float]:
    """{tag: value} of one epoch's record (a dataclass such as EpochRecord), without what does not apply."""
    scalars: dict[str, float] = {}
    for item in dataclasses.fields(record):
        if item.name == STEP_COLUMN:
            continue
        value = getattr(record, item.name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            continue
        if isinstance(value, float) and math.isnan(value):
            continue
        if item.name in _NOT_APPLICABLE_WHEN_NEGATIVE and value == NOT_APPLICABLE:
            continue
        scalars[scalar_tag(item.name)] = float(value)
    return scalars


class TensorBoardLog:
    """A SummaryWriter on OUT/tensorboard that writes one point per column and epoch."""

    def __init__(self, out_dir: Path | str, overwrite: bool = False) -> None:
        """With `overwrite`, earlier event files in OUT/tensorboard are removed (like progress.csv)."""
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError as exc:
            raise DcurError(f"TensorBoard logging needs the tensorboard package ({exc}); install it "
                            "or pass --no-tensorboard") from None
        self.log_dir = Path(out_dir) / TENSORBOARD_DIR
        if overwrite and self.log_dir.is_dir():
            for old in self.log_dir.glob("events.out.tfevents.*"):
                old.unlink()
        try:
            self._writer = SummaryWriter(log_dir=str(self.log_dir))
        except OSError as exc:
            raise DcurError(f"cannot write TensorBoard logs to {self.log_dir}: {exc}") from None
        self.closed = False

    def write_epoch(self, record: Any) -> None:
        step = int(getattr(record, STEP_COLUMN))
        for tag, value in epoch_scalars(record).items():
            self._writer.add_scalar(tag, value, global_step=step, new_style=True, double_precision=True)
        self._writer.flush()

    def close(self) -> None:
        if not self.closed:
            self._writer.close()
            self.closed = True

    def __enter__(self) -> TensorBoardLog:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class NoTensorBoard:
    """What a run started with --no-tensorboard logs to: nothing."""

    def write_epoch(self, record: Any) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> NoTensorBoard:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        pass


def open_tensorboard(out_dir: Path | str, enabled: bool = True,
                     overwrite: bool = False) -> TensorBoardLog | NoTensorBoard:
    """A TensorBoardLog on OUT/tensorboard, or a log that writes nothing when not `enabled`."""
    return TensorBoardLog(out_dir, overwrite=overwrite) if enabled else NoTensorBoard()


def read_scalars(log_dir: Path | str) -> dict[str, list[tuple[int, float]]]:
    """{tag: [(step, value), ...]} of the event files in `log_dir` (OUT/tensorboard or OUT), in step order."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
    from tensorboard.util import tensor_util

    log_dir = Path(log_dir)
    if (log_dir / TENSORBOARD_DIR).is_dir():
        log_dir = log_dir / TENSORBOARD_DIR
    if not any(log_dir.glob("events.out.tfevents.*")):
        raise DcurError(f"{log_dir} has no TensorBoard event files")
    accumulator = EventAccumulator(str(log_dir), size_guidance={"tensors": 0, "scalars": 0})
    accumulator.Reload()
    tags = accumulator.Tags()
    out: dict[str, list[tuple[int, float]]] = {}
    for tag in tags.get("tensors", []):
        events = accumulator.Tensors(tag)
        out[tag] = sorted((int(e.step), float(tensor_util.make_ndarray(e.tensor_proto).item()))
                          for e in events)
    for tag in tags.get("scalars", []):
        out[tag] = sorted((int(e.step), float(e.value)) for e in accumulator.Scalars(tag))
    return out
