"""experiments/reference: the bag exporter and the shims that let the original DCUR student run here."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import torch

from dcur_ros.bag import BagWriter
from tests.helpers.bags import PROVENANCE, make_history

REFERENCE = Path(__file__).resolve().parents[1] / "experiments" / "reference"


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_exported_buffer_is_the_bag_in_index_order_with_spinningups_done(tmp_path: Path) -> None:
    transitions, _ = make_history(40)
    last = transitions[19]
    transitions[19] = type(last)(**{**last.__dict__, "terminated": True, "truncated": True})
    with BagWriter(tmp_path / "bag", {**PROVENANCE, "dcur.max_episode_steps": 10}) as writer:
        for t in transitions:
            writer.write_transition(t)
    exporter = REFERENCE / "export_buffer.py"
    command = [sys.executable, str(exporter), str(tmp_path / "bag"), "--out", str(tmp_path / "x")]
    short = subprocess.run(command, capture_output=True, text=True)
    assert short.returncode == 2 and "--pad-to" in short.stderr and "Traceback" not in short.stderr
    done = subprocess.run([*command, "--pad-to", "1000000"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    files = list((tmp_path / "x").glob("*/buffer/final_buffer-maxsize-1000000-steps-1000000-noise-0.1.p"))
    assert len(files) == 1
    saved = torch.load(files[0], weights_only=False)
    assert saved["obs"].shape == (1_000_000, PROVENANCE["observation_dim"])
    assert saved["obs"].dtype == np.float32
    np.testing.assert_array_equal(saved["obs"][:40],
                                  np.array([t.observation for t in transitions], np.float32))
    np.testing.assert_array_equal(saved["obs2"][:40],
                                  np.array([t.next_observation for t in transitions], np.float32))
    np.testing.assert_array_equal(saved["act"][:40], np.array([t.action for t in transitions], np.float32))
    np.testing.assert_array_equal(saved["rew"][:40], np.array([t.reward for t in transitions], np.float32))
    # SpinningUp stored no done at the time limit, even where the episode also terminated (index 19).
    expected_done = [float(t.terminated and t.step != 9) for t in transitions]
    np.testing.assert_array_equal(saved["done"][:40], np.array(expected_done, np.float32))
    cleared = sum(t.terminated and t.step == 9 for t in transitions)
    assert not saved["obs"][40:].any() and f"{cleared} terminations at the time limit" in done.stdout


def test_the_old_gym_api_is_gymnasiums_reproducibly_seeded_and_resumable() -> None:
    gym = _load("reference_gym", REFERENCE / "shims" / "gym" / "__init__.py")
    gym.seed_base = 5
    first, second = gym.make("Pendulum-v1"), gym.make("Pendulum-v1")
    observation = first.reset()
    assert isinstance(observation, np.ndarray) and observation.shape == (3,)
    steps = 0
    done = False
    while not done:
        observation, reward, done, info = first.step(np.zeros(1, dtype=np.float32))
        steps += 1
        assert isinstance(reward, float)
    assert steps == 200 and info["TimeLimit.truncated"], "done is gymnasium's truncation at the time limit"
    saved = first.random_state()
    after_saved = [first.reset() for _ in range(2)]
    again = gym.make("Pendulum-v1")
    again.set_random_state(saved)
    np.testing.assert_array_equal([again.reset() for _ in range(2)], after_saved)
    assert not np.array_equal(second.reset(), gym.make("Pendulum-v1").reset()), "each env has its own seed"
    gym.seed_base = 5
    gym.made.clear()
    np.testing.assert_array_equal(gym.make("Pendulum-v1").reset(), _first_reset_of(seed=5))


def _first_reset_of(seed: int) -> np.ndarray:
    import gymnasium

    observation, _ = gymnasium.make("Pendulum-v1").reset(seed=seed)
    return observation


@pytest.mark.parametrize(("curriculum", "flags"), [
    ("all", {"c_prev": 1_000_000, "c_next": 1_000_000, "c_scale": None}),
    ("scale:c=1.1", {"c_prev": None, "c_next": None, "c_scale": 1.1}),
    ("add:p=800K,f=0", {"c_prev": 800_000, "c_next": 0, "c_scale": None}),
    ("add:f=50K", {"c_prev": 1_000_000, "c_next": 50_000, "c_scale": None}),
])
def test_curricula_become_the_original_flags(curriculum: str, flags: dict[str, object]) -> None:
    runner = _load("run_reference", REFERENCE / "run_reference.py")
    assert runner.curriculum_arguments(curriculum) == flags
