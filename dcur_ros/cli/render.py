"""`dcur render RUN [RUN ...] --out FILE.mp4|.gif`: deterministic episodes of trained policies, side by side.

What is rendered, and how the frames are counted, is in `dcur_ros.render.video`; which OpenGL
is used in `dcur_ros.render.headless` (and docs/render.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

DESCRIPTION = """\
Render deterministic episodes of each RUN's policy side by side, each labelled with its
name and the episode's return. A RUN is a run directory with a policy.pt (a teacher, a
student, a cohort member), the policy.pt itself, or a file from `dcur export` (ONNX or
TorchScript). Each acts in its own run's environment (or --env) with a = clip(pi(s)).

Episode e of every RUN starts from reset(seed=S+e) (S = --seed), the same start state for
all, and ends as the run's test episodes do: at termination or at the run's episode cap
(--max-steps to change it). A run whose episode ends first holds its last frame.
--every K keeps one frame in K: an episode of L steps gives ceil((L+1)/K) frames.

MuJoCo renders headless: MUJOCO_GL=egl, else osmesa, each tried in a child process
first; a MUJOCO_GL you set is used as it is. Writing needs the video extra:
pip install 'dcur-ros[video]' (make setup installs it).
"""


def add_render_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add `dcur render` to the `dcur` command's subparsers."""
    from dcur_ros.render.video import DEFAULT_SIZE

    parser = subparsers.add_parser(
        "render", help="videos (MP4 or GIF) of trained policies' deterministic episodes, side by side",
        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("runs", nargs="+", type=Path, metavar="RUN",
                        help="run directories with policy.pt, policy.pt files, or ONNX/TorchScript exports")
    parser.add_argument("--out", required=True, type=Path, help="the video to write: FILE.mp4 or FILE.gif")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per run (default 1)")
    parser.add_argument("--seed", type=int, default=0,
                        help="episode e starts from reset(seed=SEED+e), for every run (default 0)")
    parser.add_argument("--every", type=int, default=1, metavar="K", help="keep one frame in K (default 1)")
    parser.add_argument("--env", default=None, help="gymnasium id to act in (default: each run's own)")
    parser.add_argument("--label", action="append", default=[], metavar="NAME", dest="labels",
                        help="a run's label, one per RUN in order (default: the directory or file name)")
    parser.add_argument("--width", type=int, default=DEFAULT_SIZE,
                        help=f"each run's frame width in pixels (default {DEFAULT_SIZE})")
    parser.add_argument("--height", type=int, default=DEFAULT_SIZE,
                        help=f"frame height in pixels (default {DEFAULT_SIZE})")
    parser.add_argument("--fps", type=float, default=None,
                        help="frames per second (default: real time, render_fps / K; GIF at most 50)")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="cap each episode at this many steps (default: the run's own cap)")
    parser.set_defaults(func=cmd_render)
    return parser


def cmd_render(args: argparse.Namespace) -> int:
    from dcur_ros.render.video import describe, render_video

    result = render_video(args.runs, args.out, labels=args.labels or None, env_id=args.env,
                          episodes=args.episodes, seed=args.seed, every=args.every, width=args.width,
                          height=args.height, fps=args.fps, max_steps=args.max_steps)
    for name, episodes in result.episodes.items():
        steps = ", ".join(f"{e.episode_return:.1f} ({e.length} steps{', fell' if e.terminated else ''})"
                          for e in episodes)
        print(f"{name}: {steps}")
    print(f"wrote {result.path}: {describe(result, returns=False)}")
    return 0
