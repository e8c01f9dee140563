"""Deterministic episodes of trained policies, rendered side by side into an MP4 or a GIF.

A source is anything `dcur_ros.deploy.runtime.open_policy` runs: a run directory (teacher,
student, cohort member), its policy.pt, or an exported ONNX or TorchScript file. Each acts
with its deterministic policy, a = clip(pi(s), low, high), as in the run's test episodes.

Episode e of every source starts from `env.reset(seed=seed + e)`, so all sources start from
the same state, and an episode ends as a test episode does: at termination, or at the run's
episode cap (its `max_ep_len`, or the environment's time limit if shorter). Each episode is
played twice: once without rendering, for its return (the label says it from the first
frame on), then again, rendered; MuJoCo is deterministic, so both are the same episode.

Frames: composite frame t (t = 0 the reset state, t = 1..L after each step, L the longest
of the sources' episode e) places each source's frame t side by side; a source whose
episode ended holds its last frame. `every` keeps the frames with t % every == 0, so
episode e gives ceil((L + 1) / every) frames, each `width * sources` by `height` pixels.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dcur_ros.deploy.metadata import find_policy_file
from dcur_ros.deploy.runtime import Controller, open_policy
from dcur_ros.errors import DcurError, one_line
from dcur_ros.render import headless
from dcur_ros.render.writers import FORMATS, label_frame, open_writer, video_format

DEFAULT_SIZE = 240
"""Each source's frame is this many pixels square unless told (a multiple of 16: H.264 likes it)."""
GIF_MAX_FPS = 50
"""GIF frame delays are counted in hundredths of a second, and viewers slow delays under 2 of them."""


@dataclass(frozen=True)
class Source:
    """A policy to render: its label, its controller (policy and clip bounds), and its environment."""

    name: str
    path: Path
    controller: Controller
    env_id: str
    max_steps: int


@dataclass(frozen=True)
class Episode:
    """One source's deterministic episode: its return, its length, and whether it terminated early."""

    episode_return: float
    length: int
    terminated: bool


@dataclass(frozen=True)
class RenderResult:
    path: Path
    frames: int
    width: int
    height: int
    fps: float
    backend: str
    episodes: dict[str, list[Episode]]
    """Each source's episodes, by its label."""


def default_label(path: Path) -> str:
    """A source's label: an export's file stem, a policy.pt's or a run's directory name."""
    path = Path(path)
    if path.is_file():
        return path.parent.name if path.name == "policy.pt" else path.stem
    return path.resolve().name


def _episode_cap(controller: Controller) -> int:
    """The run's own episode cap: its max_ep_len, where that is below the environment's limit."""
    metadata = controller.info.metadata
    cap = int(metadata.get("dcur.max_episode_steps", 1000))
    try:
        train = json.loads(metadata.get("dcur.hyperparameters", "{}")).get("train") or {}
        cap = min(cap, int(train.get("max_ep_len", cap)))
    except (ValueError, TypeError, AttributeError):
        pass
    return cap


def open_source(path: str | Path, name: str | None = None, env_id: str | None = None,
                max_steps: int | None = None) -> Source:
    """The policy at `path`, its environment (the run's own unless `env_id`) and its episode cap."""
    path = Path(path)
    controller = Controller(open_policy(find_policy_file(path)))
    info = controller.info
    cap = _episode_cap(controller) if max_steps is None else int(max_steps)
    if cap < 1:
        raise DcurError(f"--max-steps must be at least 1, got {cap}")
    return Source(name or default_label(path), path, controller, env_id or info.env_id, cap)


def _make(source: Source, width: int, height: int, rendered: bool) -> Any:
    from dcur_ros.sim import make_env

    options: dict[str, Any] = {}
    if rendered:
        options = {"render_mode": "rgb_array", "width": width, "height": height}
    try:
        env = make_env(source.env_id, source.max_steps, **options)
    except TypeError:  # not a MuJoCo env: no width and height; its frames are resized instead
        env = make_env(source.env_id, source.max_steps, render_mode="rgb_array")
    obs_dim = int(np.prod(env.observation_space.shape))
    act_dim = int(np.prod(env.action_space.shape))
    info = source.controller.info
    if (obs_dim, act_dim) != (info.observation_dim, info.action_dim):
        env.close()
        raise DcurError(f"{source.name}: its policy maps {info.observation_dim} observations to "
                        f"{info.action_dim} actions; {source.env_id} has {obs_dim} and {act_dim}")
    return env


def _episode(source: Source, env: Any, seed: int) -> Iterator[tuple[float, bool, bool]]:
    """Reset with `seed`, then step the deterministic policy: (reward, terminated, done) after the reset
    (0, False, False) and after each step."""
    obs, _ = env.reset(seed=seed)
    yield 0.0, False, False
    for step in range(1, source.max_steps + 1):
        obs, reward, terminated, truncated, _ = env.step(source.controller.act(obs))
        done = bool(terminated or truncated) or step == source.max_steps
        yield float(reward), bool(terminated), done
        if done:
            return


def play(source: Source, seed: int) -> Episode:
    """The deterministic episode from `reset(seed=seed)`, not rendered."""
    env = _make(source, DEFAULT_SIZE, DEFAULT_SIZE, rendered=False)
    try:
        total, length, terminated = 0.0, -1, False
        for reward, fell, _ in _episode(source, env, seed):
            total, length, terminated = total + reward, length + 1, fell
        return Episode(total, length, terminated)
    finally:
        env.close()


@contextmanager
def rendering(sources: Sequence[Source], width: int = DEFAULT_SIZE,
              height: int = DEFAULT_SIZE) -> Iterator[list[Any]]:
    """One rendering environment per source, kept for the whole video and closed together at its end.

    The sources' environments render in turn in this one thread, each into its own OpenGL
    context. gymnasium makes a context current only when it creates it, so each render makes
    its own current first (`_make_current`), and each environment frees its GL objects with its
    own context current (`_close`): freed under another's, they would be that one's framebuffers,
    and it would read back black frames.
    """
    envs: list[Any] = []
    try:
        for source in sources:
            envs.append(_make(source, width, height, rendered=True))
        yield envs
    finally:
        for env in envs:
            _close(env)


def _viewer(env: Any) -> Any:
    return getattr(getattr(env.unwrapped, "mujoco_renderer", None), "viewer", None)


def _make_current(env: Any) -> None:
    if (viewer := _viewer(env)) is not None:
        viewer.make_context_current()


def _close(env: Any) -> None:
    if (viewer := _viewer(env)) is not None:
        viewer.make_context_current()
        viewer.con.free()
    env.close()


def episode_frames(source: Source, env: Any, seed: int, width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE,
                   every: int = 1) -> Iterator[np.ndarray | None]:
    """Frame t (uint8, height x width x 3) of the episode from `reset(seed=seed)` in `env` (one of
    `rendering`'s), t = 0 the reset state, rendered where t % every == 0 or the episode ends; None
    for the frames in between."""
    for t, (_, _, done) in enumerate(_episode(source, env, seed)):
        if t % every == 0 or done:
            _make_current(env)
            yield _sized(_render(source, env), width, height)
        else:
            yield None


def _render(source: Source, env: Any) -> Any:
    import gymnasium as gym

    try:
        return env.render()
    except gym.error.Error as exc:  # a renderer the environment needs is missing (pygame, say)
        raise DcurError(f"{source.name}: {source.env_id} cannot render ({one_line(exc)})") from None


def _sized(frame: Any, width: int, height: int) -> np.ndarray:
    frame = np.asarray(frame, dtype=np.uint8)
    if frame.shape[:2] == (height, width):
        return frame
    from PIL import Image

    return np.asarray(Image.fromarray(frame).resize((width, height), Image.Resampling.BILINEAR))


def _label(source: Source, episode: Episode, index: int, episodes: int) -> list[str]:
    line = f"return {episode.episode_return:.1f}"
    if episode.terminated:
        line += f", fell at step {episode.length}"
    if episodes > 1:
        line = f"episode {index + 1}/{episodes}: {line}"
    return [source.name, line]


_END = object()
"""What `next` gives for a source whose episode has no frames left."""


def tiled_frames(sources: Sequence[Source], envs: Sequence[Any], seed: int,
                 episodes: dict[str, list[Episode]], index: int, width: int, height: int,
                 every: int) -> Iterator[np.ndarray]:
    """Episode `index` of every source side by side, labelled, one frame in `every` (module docstring)."""
    streams = [episode_frames(source, env, seed, width, height, every)
               for source, env in zip(sources, envs, strict=True)]
    labels = [_label(source, episodes[source.name][index], index, len(episodes[source.name]))
              for source in sources]
    last: list[np.ndarray | None] = [None] * len(sources)
    ended = [False] * len(sources)
    for t in itertools.count():
        for i, stream in enumerate(streams):
            frame = None if ended[i] else next(stream, _END)
            if frame is _END:
                ended[i] = True
            elif frame is not None:
                last[i] = frame
        if all(ended):
            return
        if t % every == 0:
            yield np.concatenate([label_frame(frame, text) for frame, text in zip(last, labels, strict=True)],
                                 axis=1)


def frame_count(lengths: Sequence[int], every: int) -> int:
    """Frames of a video whose episodes' longest lengths are `lengths`: sum of ceil((L + 1) / every)."""
    return sum(math.ceil((length + 1) / every) for length in lengths)


def _fps(sources: Sequence[Source], every: int, fmt: str, fps: float | None) -> float:
    if fps is not None:
        return float(fps)
    env = _make(sources[0], DEFAULT_SIZE, DEFAULT_SIZE, rendered=False)
    real_time = float(env.metadata.get("render_fps") or 30) / every
    env.close()
    return min(real_time, GIF_MAX_FPS) if fmt == "gif" else real_time


def check_request(out: Path, sources: int, labels: Sequence[str] | None, episodes: int, every: int,
                  width: int, height: int, fps: float | None = None) -> str:
    """The video format of `out`, after checking the request; a one-line DcurError for bad input."""
    fmt = video_format(out)
    if sources < 1:
        raise DcurError("give at least one run to render")
    if labels and len(labels) != sources:
        raise DcurError(f"{len(labels)} labels for {sources} runs; give one --label per run, or none")
    if episodes < 1:
        raise DcurError(f"--episodes must be at least 1, got {episodes}")
    if every < 1:
        raise DcurError(f"--every must be at least 1, got {every}")
    if fps is not None and not fps > 0:
        raise DcurError(f"--fps must be positive, got {fps}")
    if width < 16 or height < 16 or width % 2 or height % 2:
        raise DcurError(f"frame size {width}x{height}: width and height must be even and at least 16 "
                        "(H.264 stores colour at half resolution)")
    if out.is_dir():
        raise DcurError(f"--out {out} is a directory; give the file to write")
    if not out.parent.exists():
        raise DcurError(f"--out {out}: the directory {out.parent} does not exist")
    return fmt


def render_video(paths: Sequence[str | Path], out: str | Path, *, labels: Sequence[str] | None = None,
                 env_id: str | None = None, episodes: int = 1, seed: int = 0, every: int = 1,
                 width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE, fps: float | None = None,
                 max_steps: int | None = None) -> RenderResult:
    """Render `episodes` deterministic episodes of each policy in `paths` side by side into `out`."""
    out = Path(out)
    fmt = check_request(out, len(paths), labels, episodes, every, width, height, fps)
    for path in paths:
        find_policy_file(path)
    backend = headless.choose_backend()
    headless.check_unimported(backend)
    names = list(labels) if labels else [default_label(Path(p)) for p in paths]
    if len(set(names)) != len(names):
        names = [f"{i + 1}. {name}" for i, name in enumerate(names)]
    sources = [open_source(path, name, env_id, max_steps) for path, name in zip(paths, names, strict=True)]
    played = {source.name: [play(source, seed + e) for e in range(episodes)] for source in sources}
    rate = _fps(sources, every, fmt, fps)
    count = 0
    with rendering(sources, width, height) as envs, open_writer(out, fmt, rate) as writer:
        for e in range(episodes):
            for frame in tiled_frames(sources, envs, seed + e, played, e, width, height, every):
                writer.append(frame)
                count += 1
    return RenderResult(out, count, width * len(sources), height, rate, backend, played)


def render_or_reason(paths: Sequence[str | Path], out: Path, **options: Any) -> str:
    """`render_video`, as one line for a report: what was written, or why nothing was."""
    try:
        result = render_video(paths, out, **options)
    except DcurError as exc:
        return f"no {out.name}: {exc}"
    except Exception as exc:  # a renderer's own failure must not cost the report or demo it belongs to
        return f"no {out.name}: {one_line(exc)}"
    return f"wrote {result.path} ({describe(result)})"


def describe(result: RenderResult, returns: bool = True) -> str:
    """The video in words: frames, size, rate, backend and (if `returns`) each source's returns."""
    text = (f"{result.frames} frames of {result.width}x{result.height} at {result.fps:g} fps, "
            f"MUJOCO_GL={result.backend}")
    if not returns:
        return text
    return text + "; returns: " + "; ".join(f"{name} {', '.join(f'{e.episode_return:.1f}' for e in eps)}"
                                           for name, eps in result.episodes.items())


__all__ = ["FORMATS", "Episode", "RenderResult", "Source", "episode_frames", "frame_count", "open_source",
           "play", "render_or_reason", "render_video", "tiled_frames"]
