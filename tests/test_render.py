"""`dcur render`: real tiny runs' deterministic episodes rendered headless to MP4 and GIF, read back.

Two TD3 teachers on Reacher-v5 (one epoch of 300 steps, 16x16 networks, episodes capped at
20 steps; Reacher never terminates, so every episode is 20 steps: 21 frames with the reset's)
are trained in-process once per module. With one test episode, each run's test_returns.csv
holds the deterministic episode from reset(seed=seed + 10000): a render from that seed must
report the same return. MP4s are read back with imageio (its ffmpeg), GIFs with Pillow.
"""

from __future__ import annotations

import csv
import math
import os
import sys
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import pytest
from PIL import Image, ImageSequence

from dcur_ros.cli import main as dcur
from dcur_ros.errors import DcurError
from dcur_ros.render import headless
from dcur_ros.render.video import (
    DEFAULT_SIZE,
    episode_frames,
    frame_count,
    open_source,
    play,
    render_video,
    rendering,
    tiled_frames,
)
from dcur_ros.sim import EVAL_SEED_OFFSET
from tests.helpers.project import run_dcur

ENV = "Reacher-v5"
STEPS = 20
"""Every episode's length (the runs' max_ep_len; Reacher-v5 has no termination)."""
SEEDS = (0, 1)
TINY = ["--epochs", "1", "--steps-per-epoch", "300", "--set", "start_steps=100", "--set", "update_after=100",
        "--set", "hidden_sizes=16,16", "--set", "num_test_episodes=1", "--set", f"max_ep_len={STEPS}",
        "--no-tensorboard"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("render_runs")
    made = []
    for seed in SEEDS:
        out = root / f"teacher_s{seed}"
        argv = ["teach", "--in-process", "--env", ENV, "--algo", "td3", "--seed", str(seed),
                "--out", str(out), *TINY]
        assert dcur(argv) == 0
        made.append(out)
    return made


@pytest.fixture
def headless_env():
    """The backend `render_video` writes into os.environ, taken back after the test."""
    saved = {key: os.environ.get(key) for key in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    yield
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


def _test_return(run: Path) -> float:
    with open(run / "test_returns.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert int(row["length"]) == STEPS
    return float(row["return"])


def _gif_frames(path: Path) -> tuple[list[np.ndarray], list[int]]:
    """The GIF's frames and each one's delay in ms (Pillow merges a frame equal to the one before)."""
    with Image.open(path) as image:
        frames = [(np.asarray(f.convert("RGB")), f.info["duration"]) for f in ImageSequence.Iterator(image)]
    return [f for f, _ in frames], [d for _, d in frames]


def test_mp4_holds_each_episode_frame_by_frame_and_its_return_is_the_runs_test_episode(runs, tmp_path):
    out = tmp_path / "teacher.mp4"
    test_seed = SEEDS[0] + EVAL_SEED_OFFSET
    done = run_dcur(["render", str(runs[0]), "--out", str(out), "--seed", str(test_seed), "--episodes", "2"])
    assert done.returncode == 0, done.stderr
    # Episode 1 starts where the run's one test episode started: the same deterministic episode.
    assert f"teacher_s0: {_test_return(runs[0]):.1f} ({STEPS} steps)" in done.stdout
    with imageio.get_reader(out) as reader:
        frames = [frame for frame in reader]
    assert len(frames) == 2 * (STEPS + 1) == frame_count([STEPS, STEPS], 1)
    assert {frame.shape for frame in frames} == {(DEFAULT_SIZE, DEFAULT_SIZE, 3)}
    # The arm moves: the frames are a motion, not one picture (nor black ones).
    assert min(frame.mean() for frame in frames) > 20
    assert max(np.abs(frames[i].astype(int) - frames[0]).max() for i in range(1, STEPS + 1)) > 50


def test_gif_keeps_one_frame_in_every_k_at_the_size_asked(runs, tmp_path):
    out = tmp_path / "teacher.gif"
    done = run_dcur(["render", str(runs[0]), "--out", str(out), "--every", "3", "--width", "160",
                     "--height", "96", "--fps", "10"])
    assert done.returncode == 0, done.stderr
    frames, delays = _gif_frames(out)
    assert {frame.shape for frame in frames} == {(96, 160, 3)}
    # 10 fps: 100 ms a frame; merged equal frames add their delays, so the delays count the frames.
    assert sum(delays) == 100 * math.ceil((STEPS + 1) / 3) == 100 * frame_count([STEPS], 3)
    assert len(frames) > 1


def test_two_runs_are_tiled_side_by_side_each_as_it_renders_alone(runs, tmp_path, headless_env):
    out = tmp_path / "both.gif"
    result = render_video(runs, out, labels=["seed 0", "seed 1"], every=2, fps=10)
    frames, delays = _gif_frames(out)
    assert (result.width, result.height) == (2 * DEFAULT_SIZE, DEFAULT_SIZE)
    assert {frame.shape for frame in frames} == {(DEFAULT_SIZE, 2 * DEFAULT_SIZE, 3)}
    assert sum(delays) == 100 * frame_count([STEPS], 2) == 100 * result.frames
    # The same start state for both (seed 0), different policies: the left tile is the first run's
    # own rendering (labels included), and the right tile differs from it.
    sources = [open_source(run, label) for run, label in zip(runs, ["seed 0", "seed 1"], strict=True)]
    played = {source.name: [play(source, 0)] for source in sources}
    assert [e.episode_return for e in result.episodes["seed 0"]] == [played["seed 0"][0].episode_return]
    with rendering(sources) as envs:
        tiled = list(tiled_frames(sources, envs, 0, played, 0, DEFAULT_SIZE, DEFAULT_SIZE, 2))
    with rendering(sources[:1]) as envs:
        alone = list(tiled_frames(sources[:1], envs, 0, played, 0, DEFAULT_SIZE, DEFAULT_SIZE, 2))
    assert len(tiled) == len(alone) == frame_count([STEPS], 2)
    for both, one in zip(tiled, alone, strict=True):
        assert np.array_equal(both[:, :DEFAULT_SIZE], one)
    assert any(not np.array_equal(f[:, :DEFAULT_SIZE], f[:, DEFAULT_SIZE:]) for f in tiled)
    below_labels = tiled[0][DEFAULT_SIZE // 3:]
    assert np.array_equal(below_labels[:, :DEFAULT_SIZE], below_labels[:, DEFAULT_SIZE:])


@pytest.mark.parametrize("fmt, suffix, backend", [("onnx", "onnx", "onnx"), ("torchscript", "pt", "torch")])
def test_an_export_renders_the_frames_of_its_run(runs, tmp_path, headless_env, fmt, suffix, backend):
    exported_file = tmp_path / f"exported.{suffix}"
    assert dcur(["export", str(runs[0]), "--format", fmt, "--out", str(exported_file)]) == 0
    headless.choose_backend()
    run, exported = open_source(runs[0]), open_source(exported_file)
    assert (run.controller.policy.backend, exported.controller.policy.backend) == ("torch", backend)
    assert (exported.env_id, exported.max_steps) == (ENV, STEPS)  # from the file's own metadata
    seed = SEEDS[0] + EVAL_SEED_OFFSET
    assert play(exported, seed).episode_return == pytest.approx(_test_return(runs[0]), abs=1e-4)
    with rendering([run, exported]) as envs:
        ours = list(episode_frames(run, envs[0], seed))
        theirs = list(episode_frames(exported, envs[1], seed))
    assert len(ours) == len(theirs) == STEPS + 1
    # An export acts within 1e-5 of the run's torch module: the same picture, to a pixel's rounding at most.
    for a, b in zip(ours, theirs, strict=True):
        assert np.abs(a.astype(int) - b).max() <= 1
        assert np.mean(a != b) < 1e-3


NO_EGL_DRIVER = {"__EGL_VENDOR_LIBRARY_FILENAMES": "/nonexistent/egl_vendor.json"}
"""libglvnd's EGL finds no vendor library, as on a machine without an EGL driver."""


def _without_egl() -> dict[str, str]:
    env = {**os.environ, **NO_EGL_DRIVER}
    if headless.probe("egl", env) is None:
        pytest.skip("this machine's libEGL is not libglvnd's: EGL cannot be made to fail")
    return env


def _one_line_error(done) -> str:
    assert done.returncode == 2, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    return lines[0]


def test_a_mujoco_gl_that_cannot_load_is_one_line_naming_what_to_install(runs, tmp_path):
    env = {**_without_egl(), "MUJOCO_GL": "egl"}
    done = run_dcur(["render", str(runs[0]), "--out", str(tmp_path / "x.mp4")], env=env)
    line = _one_line_error(done)
    assert line.startswith("dcur: error: MUJOCO_GL=egl cannot render here (")
    assert "apt-get install libegl1" in line
    assert not (tmp_path / "x.mp4").exists()

    done = run_dcur(["render", str(runs[0]), "--out", str(tmp_path / "x.gif")],
                    env={**os.environ, "MUJOCO_GL": "nonsense"})
    line = _one_line_error(done)
    assert "MUJOCO_GL=nonsense cannot render here" in line and "egl, osmesa or glfw" in line


def test_without_mujoco_gl_egl_then_osmesa_are_tried_and_never_a_window(runs, tmp_path):
    env = _without_egl()
    env.pop("MUJOCO_GL", None)
    if headless.probe("osmesa", env) is None:
        pytest.skip("OSMesa renders on this machine: the fallback works, nothing fails")
    done = run_dcur(["render", str(runs[0]), "--out", str(tmp_path / "x.mp4")], env=env)
    line = _one_line_error(done)
    assert line.startswith("dcur: error: no headless OpenGL for MuJoCo (egl: ")
    assert "; osmesa: " in line and "libosmesa6" in line


def test_the_chosen_backend_is_set_for_this_process_and_a_users_is_kept(headless_env):
    os.environ.pop("MUJOCO_GL", None)
    assert headless.choose_backend() in headless.HEADLESS
    assert os.environ["MUJOCO_GL"] in headless.HEADLESS
    environ = {"MUJOCO_GL": "nonsense"}
    with pytest.raises(DcurError, match="MUJOCO_GL=nonsense cannot render"):
        headless.choose_backend(environ)
    assert environ == {"MUJOCO_GL": "nonsense"}


@pytest.mark.parametrize("argv, message", [
    (["--out", "{tmp}/x.avi"], "write a .mp4 or a .gif file"),
    (["--out", "{tmp}/x.gif", "--every", "0"], "--every must be at least 1"),
    (["--out", "{tmp}/x.gif", "--episodes", "0"], "--episodes must be at least 1"),
    (["--out", "{tmp}/x.gif", "--fps", "0"], "--fps must be positive"),
    (["--out", "{tmp}/x.mp4", "--width", "101"], "must be even"),
    (["--out", "{tmp}/x.gif", "--label", "a", "--label", "b"], "2 labels for 1 runs"),
    (["--out", "{tmp}/no/such/x.gif"], "does not exist"),
])
def test_bad_requests_are_one_line_before_anything_renders(runs, tmp_path, capsys, argv, message):
    assert dcur(["render", str(runs[0]), *(a.format(tmp=tmp_path) for a in argv)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_a_missing_run_is_one_line(tmp_path, capsys):
    assert dcur(["render", str(tmp_path / "nothing"), "--out", str(tmp_path / "x.gif")]) == 2
    assert "no such run directory or policy file" in capsys.readouterr().err


def test_without_the_video_extra_mp4_says_what_to_install(monkeypatch, tmp_path):
    from dcur_ros.render.writers import open_writer

    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(DcurError, match=r"pip install 'dcur-ros\[video\]'"), \
            open_writer(tmp_path / "x.mp4", "mp4", 25):
        pass


def test_report_video_writes_one_per_row_and_says_which_runs_have_no_policy(runs, tmp_path, capsys,
                                                                            headless_env):
    students = tmp_path / "students"
    argv = ["learn", "--in-process", "--bag", str(runs[0]), "--curriculum", "all,scale:c=1.1",
            "--seeds", "1-2", "--out", str(students), "--epochs", "1", "--steps-per-epoch", "200", "--set",
            "update_after=100", "--set", "hidden_sizes=16,16", "--set", "num_test_episodes=1", "--set",
            f"max_ep_len={STEPS}", "--no-tensorboard"]
    assert dcur(argv) == 0
    members = sorted(p.name for p in students.iterdir() if (p / "policy.pt").is_file())
    assert members == ["all_s1", "all_s2", "scale_c1.1_s1", "scale_c1.1_s2"]
    (students / "all_s2" / "policy.pt").unlink()
    for member in ("scale_c1.1_s1", "scale_c1.1_s2"):
        (students / member / "policy.pt").unlink()
    capsys.readouterr()
    out = tmp_path / "report"
    assert dcur(["report", str(students), "--teacher", str(runs[0]), "--out", str(out), "--no-figures",
                 "--video", "gif"]) == 0
    printed = capsys.readouterr().out
    assert "left out, no policy.pt: all_s2" in printed
    assert "no video for C_scale(t; c=1.10): no policy.pt in scale_c1.1_s1, scale_c1.1_s2" in printed
    videos = sorted(p.name for p in (out / "videos").iterdir())
    assert videos == ["C_add_t_f=N.gif", "teacher.gif"]
    for name in videos:
        frames, _ = _gif_frames(out / "videos" / name)
        assert frames[0].shape == (DEFAULT_SIZE, DEFAULT_SIZE, 3)  # one tile: the one run with a policy


def test_demo_shows_the_teacher_and_a_student_of_each_curriculum_from_one_start_state(tmp_path, capsys,
                                                                                      headless_env):
    out = tmp_path / "demo"
    argv = ["demo", "--in-process", "--teacher-epochs", "1", "--student-epochs", "1", "--steps-per-epoch",
            "300", "--seeds", "90", "91", "--curricula", "all", "scale:c=1.1", "--set", "start_steps=100",
            "--set", "update_after=100", "--set", "hidden_sizes=16,16", "--jobs", "1", "--out", str(out)]
    assert dcur(argv) == 0
    printed = capsys.readouterr().out
    assert f"[demo] video: wrote {out / 'policies.gif'}" in printed
    for label in ("returns: teacher ", "; C_add(t; f=N) ", "; C_scale(t; c=1.10) "):
        assert label in printed
    frames, delays = _gif_frames(out / "policies.gif")
    # The teacher and one student of each curriculum (of the two seeds, the first).
    assert {frame.shape for frame in frames} == {(DEFAULT_SIZE, 3 * DEFAULT_SIZE, 3)}
    assert sum(delays) == 20 * (50 + 1)  # Reacher-v5's 50 steps at its 50 fps
    # The same start state: below the labels, the three tiles of the first frame are one picture.
    tiles = np.split(frames[0][DEFAULT_SIZE // 3:], 3, axis=1)
    for other in tiles[1:]:
        assert np.array_equal(tiles[0], other)
