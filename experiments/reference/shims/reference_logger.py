"""`spinup.utils.logx.EpochLogger` without MPI or TensorFlow, writing dcur's run files and checkpoints."""

from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

PROGRESS_COLUMNS = (
    "epoch", "env_steps", "gradient_steps", "test_return_mean", "test_return_std", "test_return_min",
    "test_return_max", "test_length_mean", "q1_mean", "q2_mean", "loss_q", "loss_pi", "window_low",
    "window_high", "student_buffer_size", "train_return_mean", "overlap", "wall_time",
)
"""dcur's progress.csv, so that `dcur report` reads the reference's runs beside its own."""

STUDENT_FUNCTION = "td3Student"

FIRST_UPDATE = 1000
"""td3Student's update_after as offline_rl.py runs it: its first gradient step. (A resumed run
passes a later update_after to continue its loop, so the logger does not read it from there.)"""


class CheckpointHooks:
    """What the runner does at the two points where the reference code calls its logger.

    `started(frame_locals)` runs at `save_state(itr=0)`, after td3Student has built its
    networks, optimizers and buffer and before its first update; `epoch_done(frame_locals,
    elapsed)` runs after each epoch's row is written. Both see td3Student's local variables.
    """

    def started(self, frame_locals: dict[str, Any]) -> float:
        """Return the wall time already spent (0 for a fresh run)."""
        return 0.0

    def epoch_done(self, frame_locals: dict[str, Any], elapsed: float) -> None:
        pass


hooks = CheckpointHooks()


def _student_locals() -> dict[str, Any]:
    frame = sys._getframe(1)
    while frame is not None and frame.f_code.co_name != STUDENT_FUNCTION:
        frame = frame.f_back
    if frame is None:
        raise RuntimeError(f"the logger is called from outside {STUDENT_FUNCTION}")
    return dict(frame.f_locals)


def colorize(string: str, color: str, bold: bool = False, highlight: bool = False) -> str:
    return string


def _mean(values: list[Any]) -> float:
    return float(np.mean(np.concatenate([np.ravel(v) for v in values]))) if values else math.nan


class EpochLogger:
    """The calls td3Student makes: store, log_tabular, dump_tabular, save_config, save_state."""

    def __init__(self, output_dir: str | None = None, output_fname: str = "progress.txt",
                 exp_name: str | None = None) -> None:
        self.output_dir = str(output_dir)
        self.exp_name = exp_name
        self.out = Path(self.output_dir)
        self.out.mkdir(parents=True, exist_ok=True)
        self.epoch_dict: dict[str, list[Any]] = {}
        self.row: dict[str, Any] = {}
        self.config: dict[str, Any] = {}
        self.elapsed_before = 0.0
        self.start = time.monotonic()

    def log(self, msg: str, color: str = "green") -> None:
        print(msg, flush=True)

    def save_config(self, config: dict[str, Any]) -> None:
        self.config = {key: value for key, value in config.items() if key != "logger_kwargs"}

    def setup_pytorch_saver(self, what_to_save: Any) -> None:
        self.model = what_to_save

    def save_state(self, state_dict: dict[str, Any], itr: int | None = None) -> None:
        if itr == 0:
            self.elapsed_before = hooks.started(_student_locals())
            self.start = time.monotonic()

    def store(self, **kwargs: Any) -> None:
        for key, value in kwargs.items():
            self.epoch_dict.setdefault(key, []).append(value)

    def get_stats(self, key: str) -> tuple[float, float]:
        values = np.concatenate([np.ravel(v) for v in self.epoch_dict[key]])
        return float(np.mean(values)), float(np.std(values))

    def log_tabular(self, key: str, val: Any = None, with_min_and_max: bool = False,
                    average_only: bool = False) -> None:
        self.row[key] = val if val is not None else list(self.epoch_dict.get(key, []))

    def dump_tabular(self) -> None:
        student = _student_locals()
        buffer = student["replay_buffer"]
        epoch = int(self.row["Epoch"])
        returns = [float(r) for r in self.row["TestEpRet"]]
        lengths = [int(n) for n in self.row["TestEpLen"]]
        elapsed = self.elapsed_before + time.monotonic() - self.start
        progress = {
            "epoch": epoch,
            "env_steps": 0,
            "gradient_steps": int(self.row["TotalGradSteps"]) + 1 - FIRST_UPDATE,
            "test_return_mean": float(np.mean(returns)),
            "test_return_std": float(np.std(returns)),
            "test_return_min": float(np.min(returns)),
            "test_return_max": float(np.max(returns)),
            "test_length_mean": float(np.mean(lengths)),
            "q1_mean": _mean(self.row["Q1Vals"]),
            "q2_mean": _mean(self.row["Q2Vals"]),
            "loss_q": _mean(self.row["LossQ"]),
            "loss_pi": _mean(self.row["LossPi"]),
            "window_low": int(buffer.curr_min),
            "window_high": int(buffer.curr_max),
            "student_buffer_size": 0,
            "train_return_mean": math.nan,
            "overlap": math.nan,
            "wall_time": elapsed,
        }
        _append_csv(self.out / "progress.csv", PROGRESS_COLUMNS, [progress])
        _append_csv(self.out / "test_returns.csv", ("epoch", "episode", "return", "length"),
                    [{"epoch": epoch, "episode": k, "return": r, "length": n}
                     for k, (r, n) in enumerate(zip(returns, lengths, strict=True))])
        print(f"epoch {epoch}: test return {progress['test_return_mean']:.1f}, "
              f"window [{buffer.curr_min}, {buffer.curr_max}), {elapsed:.0f} s", flush=True)
        self.row, self.epoch_dict = {}, {}
        hooks.epoch_done(student, elapsed)


def _append_csv(path: Path, columns: tuple[str, ...], rows: list[dict[str, Any]]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns)
        if new:
            writer.writeheader()
        writer.writerows(rows)
        handle.flush()
        os.fsync(handle.fileno())


def write_json(path: Path, value: Any) -> None:
    """Replace `path` whole with `value` as JSON."""
    partial = path.with_suffix(path.suffix + ".partial")
    partial.write_text(json.dumps(value, indent=2, default=str) + "\n")
    os.replace(partial, path)
