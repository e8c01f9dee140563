"""`dcur export RUN_DIR --format onnx|torchscript --out FILE`: a run's deterministic policy, exported.

What each algorithm's export computes is in `dcur_ros.deploy.policy` (and docs/deploy.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dcur_ros.deploy.metadata import INPUT_NAME, OUTPUT_NAME, find_policy_file


def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `dcur export` to the `dcur` command's subparsers."""
    parser = subparsers.add_parser(
        "export", help="export a run's deterministic policy to ONNX or TorchScript",
        description=(
            "Export the deterministic policy of a run (a teacher, a student or a cohort member: any "
            f"directory with a policy.pt, or the file) as a graph from {INPUT_NAME} (float32 [batch, "
            f"obs_dim]) to {OUTPUT_NAME} (float32 [batch, act_dim]). TD3: the actor. SAC: the mean action "
            "act_limit * tanh(mu(s)). BCQ: Fujimoto's action selection (decode, perturb, the candidate "
            "with the highest Q1) over n_act_samples latents drawn once, N(0, I) clipped to [-0.5, 0.5], "
            "from --bcq-latent-seed, held in the graph. The file carries the environment's dimensions, "
            "the action bounds and the run's provenance as metadata (ONNX metadata_props; TorchScript "
            "extra file dcur.json). An ONNX file is checked with onnxruntime against torch on 1,000 "
            "random observations (within 1e-5) before this command succeeds."),
    )
    parser.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                        help="a run directory with policy.pt (teacher, student, cohort member), or the file")
    parser.add_argument("--format", choices=("onnx", "torchscript"), default="onnx", dest="fmt",
                        help="onnx (default; runs with onnxruntime alone) or torchscript (torch.jit.load)")
    parser.add_argument("--out", required=True, type=Path, help="the file to write")
    parser.add_argument("--bcq-latent-seed", type=int, default=0,
                        help="BCQ: seed of the fixed latents the export decodes (default 0)")
    parser.set_defaults(func=cmd_export)
    return parser


def cmd_export(args: argparse.Namespace) -> int:
    find_policy_file(args.run_dir)  # a wrong path fails here, before torch is imported
    from dcur_ros.deploy.policy import export_policy

    result = export_policy(args.run_dir, args.fmt, args.out, latent_seed=args.bcq_latent_seed)
    spec = result.policy.spec
    line = (f"wrote {result.path} ({args.fmt}: {result.policy.algo} on {spec.env_id}, observation "
            f"{spec.observation_dim} -> action {spec.action_dim} in [{list(spec.action_low)}, "
            f"{list(spec.action_high)}])")
    print(line)
    if result.check is not None:
        print(f"onnxruntime matches torch: {result.check.describe()}")
    return 0
