#!/usr/bin/env python3
"""Run the original DCUR `td3Student` (DanielTakeshi/DCUR, unmodified) on a dcur teacher's exported buffer.

Only shims stand between it and this machine: `gym` (the old API over gymnasium), its logger
(dcur's run files instead of MPI and TensorFlow) and the package import (the original
`spinup/__init__.py` imports TensorFlow and every algorithm). Its update, sampling,
curriculum and evaluation code run as written. The run checkpoints after every epoch and a
second call with the same arguments resumes it (see README.md, "Resume").
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import types
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "shims"))

import gym  # noqa: E402  (the shim)
import numpy as np  # noqa: E402
import reference_logger  # noqa: E402
import torch  # noqa: E402

ONE_MILLION = 1_000_000
CHECKPOINT = "checkpoint.pt"


def curriculum_arguments(curriculum: str) -> dict[str, Any]:
    """dcur's curriculum string as offline_rl.py's flags: `all` is `--c_prev 1000000 --c_next 1000000`."""
    if curriculum == "all":
        return {"c_prev": ONE_MILLION, "c_next": ONE_MILLION, "c_scale": None}
    scale = re.fullmatch(r"scale:c=([0-9.]+)", curriculum)
    if scale:
        return {"c_prev": None, "c_next": None, "c_scale": float(scale.group(1))}
    add = re.fullmatch(r"add:(?:p=(\w+))?,?(?:f=(\w+))?", curriculum)
    if add and (add.group(1) or add.group(2)):
        def count(text: str | None) -> int:
            if text is None:
                return ONE_MILLION
            units = {"K": 1_000, "M": ONE_MILLION}
            return int(float(text[:-1]) * units[text[-1]]) if text[-1] in units else int(text)
        return {"c_prev": count(add.group(1)), "c_next": count(add.group(2)), "c_scale": None}
    raise SystemExit(f"error: curriculum {curriculum!r} is not all, scale:c=C or add:p=P,f=F")


def experiment_name(env_id: str, epochs: int, flags: dict[str, Any]) -> str:
    """The name bash/paper/offline_hopper.sh gives (without `_overlap`: the overlap diagnostic is off)."""
    env = env_id.split("-")[0].lower()
    if flags["c_scale"] is not None:
        return f"{env}_td3_offline_curriculum_ep_{epochs}_logged_scale_{flags['c_scale']:.2f}t"
    return f"{env}_td3_offline_curriculum_ep_{epochs}_logged_p_{flags['c_prev']}_n_{flags['c_next']}"


def install_original(checkout: Path) -> types.ModuleType:
    """Import the original offline_rl.py with the shims in place of what it cannot have here."""
    package = types.ModuleType("spinup")
    package.__path__ = [str(checkout / "spinup")]
    package.EpochLogger = reference_logger.EpochLogger
    sys.modules["spinup"] = package
    utils = types.ModuleType("spinup.utils")
    utils.__path__ = [str(checkout / "spinup" / "utils")]
    sys.modules["spinup.utils"] = utils
    sys.modules["spinup.utils.logx"] = reference_logger
    import spinup.teaching.offline_rl as offline_rl
    return offline_rl


def _git_commit(checkout: Path) -> str:
    try:
        return subprocess.run(["git", "-C", str(checkout), "rev-parse", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _save(path: Path, value: Any) -> None:
    partial = path.with_suffix(".partial")
    torch.save(value, partial)
    os.replace(partial, path)


def _truncate_csv(path: Path, epochs: int) -> None:
    if not path.exists():
        return
    lines = path.read_text().splitlines(keepends=True)
    kept = lines[:1] + [line for line in lines[1:] if int(line.split(",", 1)[0]) <= epochs]
    path.write_text("".join(kept))


class Checkpoints(reference_logger.CheckpointHooks):
    """Saves td3Student's whole state after every epoch and puts it back on a resumed start.

    A resumed run calls td3Student with `update_after` set to the next step, so that its loop
    `for t in range(update_after, total_steps)` continues where it stopped. td3Student then sets
    its first window to [0, update_after) before its first update; the window the checkpoint
    saved is put back in its place, once. Nothing else of the original changes.
    """

    def __init__(self, out: Path, config: dict[str, Any], resume: dict[str, Any] | None) -> None:
        self.out, self.config, self.resume = out, config, resume

    def started(self, student: dict[str, Any]) -> float:
        if self.resume is None:
            reference_logger.write_json(self.out / "config.json", self.config)
            return 0.0
        state = self.resume
        student["ac"].load_state_dict(state["ac"])
        student["ac_targ"].load_state_dict(state["ac_targ"])
        student["pi_optimizer"].load_state_dict(state["pi_optimizer"])
        student["q_optimizer"].load_state_dict(state["q_optimizer"])
        np.random.set_state(state["numpy_random"])
        torch.set_rng_state(state["torch_random"])
        for env, env_state in zip(gym.made, state["envs"], strict=True):
            env.set_random_state(env_state)
        buffer = student["replay_buffer"]
        first_window = buffer.set_curriculum_values

        def restore_window(min_value: int, max_value: int) -> None:
            buffer.set_curriculum_values = first_window
            buffer.curr_min, buffer.curr_max = state["window"]
            buffer.do_curriculum = state["do_curriculum"]

        buffer.set_curriculum_values = restore_window
        print(f"resumed after epoch {state['epoch']} (step {state['t']})", flush=True)
        return float(state["elapsed"])

    def epoch_done(self, student: dict[str, Any], elapsed: float) -> None:
        buffer = student["replay_buffer"]
        _save(self.out / CHECKPOINT, {
            "epoch": int(student["epoch"]), "t": int(student["t"]), "elapsed": elapsed,
            "ac": student["ac"].state_dict(), "ac_targ": student["ac_targ"].state_dict(),
            "pi_optimizer": student["pi_optimizer"].state_dict(),
            "q_optimizer": student["q_optimizer"].state_dict(),
            "numpy_random": np.random.get_state(), "torch_random": torch.get_rng_state(),
            "envs": [env.random_state() for env in gym.made],
            "window": (int(buffer.curr_min), int(buffer.curr_max)), "do_curriculum": buffer.do_curriculum,
        })


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkout", type=Path, default=HERE / "DCUR", help="the pinned DCUR checkout")
    parser.add_argument("--buffer", type=Path, required=True, help="final_buffer-...p from export_buffer.py")
    parser.add_argument("--curriculum", required=True, help="all, scale:c=1.1, add:p=800K,f=0, ...")
    parser.add_argument("--seed", type=int, required=True)
    parser.add_argument("--epochs", type=int, default=250)
    parser.add_argument("--steps-per-epoch", type=int, default=4000,
                        help="td3Student's steps_per_epoch (offline_rl.py keeps 4000; shorter for probes)")
    parser.add_argument("--out", type=Path, required=True, help="the run directory (dcur's run files)")
    parser.add_argument("--probe", action="store_true", help="allow a padded buffer (cost probes only)")
    args = parser.parse_args(argv)
    if not args.buffer.is_file():
        print(f"error: buffer {args.buffer} does not exist (run export_buffer.py)", file=sys.stderr)
        return 2
    if not (args.checkout / "spinup" / "teaching" / "offline_rl.py").is_file():
        print(f"error: {args.checkout} is not a DCUR checkout (run setup.sh)", file=sys.stderr)
        return 2
    export = reference_logger.json.loads((args.buffer.parent / "export.json").read_text())
    flags = curriculum_arguments(args.curriculum)
    total_steps = args.epochs * args.steps_per_epoch
    if export["padded_to"] is not None:
        reach = (min(ONE_MILLION, int(flags["c_scale"] * total_steps)) if flags["c_scale"] is not None
                 else min(ONE_MILLION, total_steps + flags["c_next"]))
        if not args.probe or reach > export["transitions"]:
            print(f"error: {args.buffer} is padded ({export['transitions']} real rows); only a --probe whose "
                  f"windows stay within them may use it (this one reaches {reach})", file=sys.stderr)
            return 2
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    status = out / "status.json"
    if status.exists() and reference_logger.json.loads(status.read_text()).get("state") == "done":
        print(f"{out} is done")
        return 0
    resume = torch.load(out / CHECKPOINT, weights_only=False) if (out / CHECKPOINT).exists() else None
    if resume is None:
        for name in ("progress.csv", "test_returns.csv"):
            (out / name).unlink(missing_ok=True)
    else:
        for name in ("progress.csv", "test_returns.csv"):
            _truncate_csv(out / name, resume["epoch"])

    torch.set_num_threads(1)
    # td3Student torch.loads a dict of numpy arrays (our own export), which weights_only refuses.
    os.environ.setdefault("TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD", "1")
    os.environ.setdefault("SPINUP_DATA_DIR", str(out / "spinup_data"))
    gym.seed_base = args.seed
    offline_rl = install_original(args.checkout)
    exp_name = experiment_name(export["env_id"], args.epochs, flags)
    t_source = export["t_source"]
    cli = argparse.Namespace(
        env=export["env_id"], hid=256, l=2, gamma=0.99, seed=args.seed, epochs=args.epochs,
        exp_name=exp_name, algorithm="td3", buffer_size=ONE_MILLION, buffer_path=str(args.buffer),
        np_path=None, tp_path=None, n_alpha=None, t_source=t_source, r_baseline=1, curriculum="logged",
        gt_shaping_logged=False, overlap=False, sparse=False, **flags)
    offline_rl.sanity_check_args(cli)
    offline_rl.check_curriculum(cli)

    commit = _git_commit(args.checkout)
    config = {
        "command": "learn", "env_id": export["env_id"], "bag": export["bag"], "curriculum": args.curriculum,
        "online_percent": 0.0, "algo_name": "td3",
        "implementation": f"DanielTakeshi/DCUR@{commit[:7]} td3Student",
        "train": {"epochs": args.epochs, "steps_per_epoch": args.steps_per_epoch, "update_after": 1000,
                  "update_every": 50, "num_test_episodes": 10, "max_ep_len": 1000, "seed": args.seed},
        "algo": {"hidden_sizes": [256, 256], "gamma": 0.99, "polyak": 0.995, "pi_lr": 0.001, "q_lr": 0.001,
                 "batch_size": 100, "act_noise": 0.1, "target_noise": 0.2, "noise_clip": 0.5,
                 "policy_delay": 2},
        "teacher_size": export["transitions"], "teacher_provenance": export["provenance"],
        "reference": {"repository": "https://github.com/DanielTakeshi/DCUR", "commit": commit,
                      "function": "spinup/teaching/offline_rl.py:td3Student", "exp_name": exp_name,
                      "t_source": t_source, "buffer": args.buffer.name, "probe": args.probe,
                      "flags": {"curriculum": "logged", **{k: v for k, v in flags.items() if v is not None}}},
        "versions": {"python": platform.python_version(), "torch": torch.__version__,
                     "numpy": np.__version__, "gymnasium": gym.gymnasium.__version__},
    }
    reference_logger.hooks = Checkpoints(out, config, resume)
    offline_rl.td3Student(
        lambda: gym.make(cli.env), actor_critic=offline_rl.td3_core.MLPActorCritic,
        ac_kwargs=dict(hidden_sizes=[cli.hid] * cli.l), gamma=cli.gamma, seed=cli.seed, epochs=cli.epochs,
        steps_per_epoch=args.steps_per_epoch,
        update_after=1000 if resume is None else resume["t"] + 1,
        logger_kwargs=dict(output_dir=str(out), exp_name=exp_name), buffer_path=cli.buffer_path,
        buffer_size=cli.buffer_size, np_path=cli.np_path, env_arg=cli.env, n_alpha=cli.n_alpha,
        r_baseline=cli.r_baseline, gt_shaping_logged=cli.gt_shaping_logged, tp_path=cli.tp_path,
        curriculum=cli.curriculum, c_prev=cli.c_prev, c_next=cli.c_next, c_scale=cli.c_scale,
        overlap=cli.overlap, sparse=cli.sparse)
    reference_logger.write_json(status, {"state": "done"})
    (out / CHECKPOINT).unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
