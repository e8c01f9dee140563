"""`dcur rollout`: teacher data from a trained teacher's final policy rolled out with noise.

``dcur rollout --teacher T --noise SPEC --steps N --seed S --out DIR`` loads T/policy.pt
(written by ``dcur teach``), rolls the policy out in ``Simulator(env_id, S)`` with the
paper's Gaussian or uniform noise (`dcur_ros.appendix.rollout`), and writes DIR/bag, a teacher
bag that ``dcur learn --bag DIR`` accepts, and DIR/rollout.json (the summary).

By default only the noise-free steps are recorded and N counts recorded tuples, as in
the original DCUR code's 'filter' mode (``uniformeps_0.0_0.5_0.9_filter`` there is
``--noise gaussian:max_std=0.5,prob=0.9`` here); the bag stays gap-free, with episodes
made of each environment episode's recorded tuples (see `dcur_ros.appendix.rollout`).
``--no-filter`` records every environment step, noisy or not, and N counts environment
steps. The bag's provenance records the choice as ``dcur.rollout_filter`` (true/false),
rollout.json as ``filter``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from dcur_ros.appendix.rollout import NoiseSpec, RolloutSummary, rollout
from dcur_ros.bag.writer import BagWriter
from dcur_ros.errors import DcurError
from dcur_ros.provenance import spec_provenance
from dcur_ros.run import BAG_SUBDIR
from dcur_ros.sim import make_simulator

SUMMARY_FILE = "rollout.json"
"""The rollout summary inside --out, next to the bag."""


def add_rollout_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `dcur rollout` to the `dcur` command's subparsers."""
    parser = subparsers.add_parser(
        "rollout", help="roll out a trained teacher's final policy with noise and record it as a bag",
        description=(
            "Teacher data from the final teacher policy rolled out with noise (DCUR appendix, "
            "'Roll out Snapshot Plus Noise'). Gaussian: per episode sigma_k ~ Unif(0, max_std), "
            "each step a = pi(s) + N(0, sigma_k^2 I) with probability prob (clipped to the "
            "action bounds). Uniform: per episode xi_k ~ Unif(0, max_prob), each step a uniform "
            "random action with probability xi_k. Otherwise a = pi(s), the deterministic policy. "
            "By default only the noise-free steps are recorded (the original DCUR code's 'filter' mode); "
            "--no-filter records every step."
        ),
    )
    parser.add_argument("--teacher", required=True, type=Path,
                        help="a `dcur teach` output directory (with policy.pt) or a policy.pt file")
    parser.add_argument("--noise", required=True,
                        help="gaussian:max_std=LAMBDA,prob=XI or uniform:max_prob=XI_MAX")
    parser.add_argument("--steps", required=True, type=int,
                        help="transitions to record: noise-free steps, or with --no-filter environment steps")
    parser.add_argument("--filter", action=argparse.BooleanOptionalAction, default=True,
                        help="record only the noise-free steps, as the original DCUR code did (default); "
                             "the noisy steps are still taken in the environment. --no-filter records "
                             "every step")
    parser.add_argument("--seed", required=True, type=int,
                        help="seeds the environment, the noise and torch")
    parser.add_argument("--out", required=True, type=Path,
                        help=f"output directory: OUT/{BAG_SUBDIR} and OUT/{SUMMARY_FILE}")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    parser.set_defaults(func=cmd_rollout)
    return parser


def _check_out(out: Path, teacher: Path, overwrite: bool) -> None:
    if out.exists() or out.is_symlink():
        if not out.is_dir():
            raise DcurError(f"--out {out} exists and is not a directory")
        if not overwrite:
            raise DcurError(f"--out {out} exists; pass --overwrite to replace it")
    teacher_dir = teacher if teacher.is_dir() else teacher.parent
    if out.resolve() == teacher_dir.resolve():
        raise DcurError(f"--out {out} is the teacher's run directory; its bag would be replaced")


def _max_ep_len(run_config: dict[str, Any], default: int) -> int:
    train = run_config.get("train")
    value = train.get("max_ep_len") if isinstance(train, dict) else None
    return int(value) if isinstance(value, int) and value > 0 else default


def cmd_rollout(args: argparse.Namespace) -> int:
    """Run `dcur rollout`; returns the exit status (DcurError for user problems)."""
    import numpy as np
    import torch
    from tqdm import tqdm

    from dcur_ros.algos.numerics import use_run_numerics  # torch: only when a rollout runs
    from dcur_ros.results.policy_file import load_policy

    noise = NoiseSpec.parse(args.noise)
    if args.steps <= 0:
        raise DcurError(f"--steps must be positive, got {args.steps}")
    if args.filter:
        noise.check_filterable()  # before --out is touched
    teacher: Path = args.teacher
    out: Path = args.out
    _check_out(out, teacher, args.overwrite)
    agent, spec, run_config = load_policy(teacher)
    max_ep_len = _max_ep_len(run_config, spec.max_episode_steps)

    torch.manual_seed(args.seed)
    use_run_numerics(1)
    rng = np.random.default_rng(args.seed)
    env = make_simulator(spec.env_id, args.seed, max_ep_len)
    provenance = {
        **spec_provenance(env.spec, args.seed),
        "dcur.algo": str(run_config.get("algo_name", getattr(agent, "algo", "unknown"))),
        "dcur.hyperparameters": json.dumps(run_config, sort_keys=True),
        "dcur.producer": "in-process",
        "dcur.data_source": "rollout",
        "dcur.noise": noise.spec,
        "dcur.rollout_filter": bool(args.filter),
        "dcur.teacher_run": str(teacher),
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        bar = tqdm(total=args.steps, desc=f"rollout {spec.env_id} {noise.spec}", unit="step", disable=None)
        try:
            with BagWriter(out / BAG_SUBDIR, provenance, overwrite=args.overwrite) as bag:
                summary = rollout(agent, env, noise, args.steps, max_ep_len, rng, bag, on_steps=bar.update,
                                  filter_noisy=args.filter)
        finally:
            bar.close()
    finally:
        env.close()
    write_summary(out / SUMMARY_FILE, summary, teacher=teacher, env_id=spec.env_id, seed=args.seed,
                  max_ep_len=max_ep_len)
    return 0


def write_summary(path: Path, summary: RolloutSummary, **extra: Any) -> None:
    """DIR/rollout.json: the summary (episodes, mean return, noise, ...) plus `extra`."""
    data = {**summary.to_dict(), **{k: str(v) if isinstance(v, Path) else v for k, v in extra.items()}}
    path.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
