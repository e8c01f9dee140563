"""Teacher data from the final policy rolled out with noise (DCUR appendix, rollout plus noise)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dcur_ros.appendix.rollout import NoiseSpec, RolloutSummary, rollout
from dcur_ros.cli import main
from dcur_ros.cli.rollout import SUMMARY_FILE, add_rollout_parser
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec, EpisodeResult, EvaluationResult, Transition

torch.set_num_threads(1)

POLICY_ACTION = np.array([0.25, -0.5])


class FakeEnv:
    """An EnvPort whose episodes last `ep_len` steps (terminated) and whose state is a counter."""

    def __init__(self, ep_len: int, low: tuple[float, ...] = (-1.0, -1.0),
                 high: tuple[float, ...] = (1.0, 1.0), limit: int = 1000) -> None:
        self.spec = EnvSpec("Fake-v0", 3, 2, low, high, limit)
        self.ep_len = ep_len
        self.next_index = 0
        self.episode = -1
        self.step_in_episode = 0
        self.obs = np.zeros(3)

    def reset(self) -> np.ndarray:
        self.episode += 1
        self.step_in_episode = 0
        self.obs = np.array([float(self.episode), 0.0, 1.0])
        return self.obs.copy()

    def step(self, action: np.ndarray) -> Transition:
        action = np.asarray(action, dtype=np.float64)
        assert action.shape == (2,)
        assert np.all(action >= self.spec.action_low) and np.all(action <= self.spec.action_high)
        next_obs = self.obs + np.array([0.0, 1.0, 0.0])
        self.step_in_episode += 1
        transition = Transition(self.next_index, self.episode, self.step_in_episode - 1, self.obs, action,
                                1.0, next_obs, self.step_in_episode >= self.ep_len, False)
        self.next_index += 1
        self.obs = next_obs
        return transition


class FakeAgent:
    """pi(s) = POLICY_ACTION; exploration (never asked for here) would be an error."""

    algo = "fake"

    def __init__(self, spec: EnvSpec) -> None:
        self.spec = spec

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        assert deterministic, "the rollout uses the deterministic policy pi_{theta_T}"
        return POLICY_ACTION.copy()


class ListSink:
    def __init__(self) -> None:
        self.transitions: list[Transition] = []
        self.episodes: list[EpisodeResult] = []

    def write_transition(self, transition: Transition) -> None:
        self.transitions.append(transition)

    def write_episode(self, episode: EpisodeResult) -> None:
        self.episodes.append(episode)

    def write_evaluation(self, evaluation: EvaluationResult) -> None:
        raise AssertionError("a rollout has no evaluations")

    def actions(self) -> np.ndarray:
        return np.stack([t.action for t in self.transitions])

    def episode_of(self) -> np.ndarray:
        return np.array([t.episode for t in self.transitions])


def run(noise: str, steps: int, ep_len: int = 50, seed: int = 0, max_ep_len: int = 1000,
        filter_noisy: bool = False, sink: object | None = None,
        **env_kwargs: tuple[float, ...]) -> tuple[ListSink, RolloutSummary]:
    env = FakeEnv(ep_len, **env_kwargs)
    sink = ListSink() if sink is None else sink
    summary = rollout(FakeAgent(env.spec), env, NoiseSpec.parse(noise), steps, max_ep_len,
                      np.random.default_rng(seed), sink, filter_noisy=filter_noisy)
    return sink, summary


# ---------------------------------------------------------------- NoiseSpec


def test_parse_gaussian_and_uniform() -> None:
    g = NoiseSpec.parse("gaussian:max_std=0.5,prob=0.9")
    assert (g.kind, g.max_std, g.prob, g.max_prob) == ("gaussian", 0.5, 0.9, None)
    assert g.spec == "gaussian:max_std=0.5,prob=0.9" and NoiseSpec.parse(g.spec) == g
    u = NoiseSpec.parse(" Uniform: max_prob = 1 ")
    assert (u.kind, u.max_prob, u.max_std, u.prob) == ("uniform", 1.0, None, None)
    assert str(u) == "uniform:max_prob=1"
    assert NoiseSpec.parse("gaussian:prob=0,max_std=0").spec == "gaussian:max_std=0,prob=0"


@pytest.mark.parametrize(("text", "needle"), [
    ("", "unknown noise kind"),
    ("ou:theta=0.15", "unknown noise kind 'ou'"),
    ("gaussian", "lacks max_std, prob"),
    ("gaussian:max_std=0.5", "lacks prob"),
    ("uniform:", "lacks max_prob"),
    ("gaussian:max_std=0.5,prob=0.9,theta=1", "unknown key 'theta'"),
    ("uniform:max_std=0.5", "unknown key 'max_std' for uniform"),
    ("uniform:max_prob", "not KEY=VALUE"),
    ("uniform:max_prob=0.5,max_prob=0.4", "given twice"),
    ("uniform:max_prob=half", "not a number"),
    ("gaussian:max_std=-0.1,prob=0.5", "must not be negative"),
    ("gaussian:max_std=0.5,prob=-0.5", "must not be negative"),
    ("gaussian:max_std=0.5,prob=1.5", "at most 1"),
    ("uniform:max_prob=1.01", "at most 1"),
    ("gaussian:max_std=nan,prob=0.5", "not a finite number"),
    ("gaussian:max_std=inf,prob=0.5", "not a finite number"),
])
def test_parse_errors_are_one_line(text: str, needle: str) -> None:
    with pytest.raises(DcurError, match=needle) as info:
        NoiseSpec.parse(text)
    assert "\n" not in str(info.value)


def test_constructor_checks_fields() -> None:
    with pytest.raises(DcurError, match="takes no max_prob"):
        NoiseSpec("gaussian", max_std=0.5, prob=0.5, max_prob=0.5)
    with pytest.raises(DcurError, match="needs max_prob"):
        NoiseSpec("uniform")


# ---------------------------------------------------------------- noise statistics


@pytest.mark.parametrize("noise", ["gaussian:max_std=0,prob=1", "gaussian:max_std=1.5,prob=0",
                                   "uniform:max_prob=0"])
def test_no_noise_is_the_deterministic_policy(noise: str) -> None:
    sink, summary = run(noise, 300)
    np.testing.assert_array_equal(sink.actions(), np.tile(POLICY_ACTION, (300, 1)))
    expected_noisy = 300 if noise.startswith("gaussian:max_std=0,") else 0  # noisy with sigma_k = 0
    assert summary.noisy_steps == expected_noisy


def test_gaussian_sigma_is_fixed_per_episode_and_uniform_in_0_lambda() -> None:
    # Wide bounds (no clipping), xi = 1: every action is pi(s) + N(0, sigma_k^2 I).
    bounds = {"low": (-100.0, -100.0), "high": (100.0, 100.0)}
    sink, summary = run("gaussian:max_std=2,prob=1", 40 * 400, ep_len=400, **bounds)
    eps = sink.actions() - POLICY_ACTION
    episode = sink.episode_of()
    sigmas = np.array(summary.episode_noise)
    assert summary.episodes == 40 and summary.noisy_steps == 40 * 400
    assert np.all((sigmas >= 0) & (sigmas <= 2)) and sigmas.std() > 0.3  # spread over (0, Lambda)
    for k, sigma in enumerate(sigmas):
        sample_std = eps[episode == k].std()
        assert sample_std == pytest.approx(sigma, rel=0.15, abs=0.01), k
        assert abs(eps[episode == k].mean()) < 4 * sigma / np.sqrt(800) + 1e-9


def test_gaussian_prob_is_the_fraction_of_noisy_steps() -> None:
    sink, summary = run("gaussian:max_std=1,prob=0.75", 8000)
    noisy = np.any(sink.actions() != POLICY_ACTION, axis=1)
    assert noisy.mean() == pytest.approx(0.75, abs=0.03)
    assert summary.noisy_fraction == pytest.approx(noisy.mean(), abs=0.01)  # sigma_k ~ 0 may hide one


def test_gaussian_actions_are_clipped_to_the_bounds() -> None:
    sink, _ = run("gaussian:max_std=5,prob=1", 2000)
    actions = sink.actions()
    assert actions.min() == -1.0 and actions.max() == 1.0


def test_uniform_fraction_is_near_expected_xi_k_and_uses_env_bounds() -> None:
    low, high = (0.0, -3.0), (2.0, 1.0)
    policy_env = {"low": low, "high": high}
    sink, summary = run("uniform:max_prob=1", 300 * 40, ep_len=40, **policy_env)
    actions = sink.actions()
    random = np.any(actions != POLICY_ACTION, axis=1)
    # E[xi_k] = Xi / 2 = 0.5; over 300 episodes the sd of the mean of xi_k is ~0.017.
    assert random.mean() == pytest.approx(0.5, abs=0.07)
    assert summary.noisy_steps == int(random.sum())
    xis = np.array(summary.episode_noise)
    assert np.all((xis >= 0) & (xis <= 1))
    per_episode = np.array([random[sink.episode_of() == k].mean() for k in range(len(xis))])
    assert np.corrcoef(per_episode, xis)[0, 1] > 0.9  # xi_k is fixed within episode k
    drawn = actions[random]
    assert np.all(drawn >= low) and np.all(drawn <= high)
    assert drawn.min(axis=0) == pytest.approx(low, abs=0.05)
    assert drawn.max(axis=0) == pytest.approx(high, abs=0.05)


def test_sink_gets_every_transition_and_finished_episode() -> None:
    sink, summary = run("uniform:max_prob=0.5", 130, ep_len=50)
    assert [t.index for t in sink.transitions] == list(range(130))
    assert [(e.episode, e.first_index, e.end_index, e.length) for e in sink.episodes] == [
        (0, 0, 50, 50), (1, 50, 100, 50)]
    assert all(e.terminated and not e.truncated and e.episode_return == 50.0 for e in sink.episodes)
    assert summary.episodes == 2 and summary.mean_return == 50.0 and summary.unfinished_steps == 30
    data = summary.to_dict()
    assert data["episodes"] == 2 and data["noise"] == "uniform:max_prob=0.5"
    json.dumps(data)


def test_max_ep_len_cuts_and_marks_truncation() -> None:
    sink, summary = run("gaussian:max_std=0.1,prob=0.5", 25, ep_len=1000, max_ep_len=10)
    assert [e.length for e in sink.episodes] == [10, 10]
    assert all(e.truncated and not e.terminated for e in sink.episodes)
    assert [t.index for t in sink.transitions if t.truncated] == [9, 19]
    assert summary.unfinished_steps == 5


def test_same_seed_same_rollout() -> None:
    a, sa = run("gaussian:max_std=1,prob=0.5", 500, seed=7)
    b, sb = run("gaussian:max_std=1,prob=0.5", 500, seed=7)
    c, _ = run("gaussian:max_std=1,prob=0.5", 500, seed=8)
    np.testing.assert_array_equal(a.actions(), b.actions())
    assert sa.episode_noise == sb.episode_noise
    assert not np.array_equal(a.actions(), c.actions())


# ---------------------------------------------------------------- filter mode (noise-free steps only)

WIDE = {"low": (-100.0, -100.0), "high": (100.0, 100.0)}  # no clipping: noisy actions differ from pi(s)


def test_filter_stores_only_noise_free_steps_and_counts_them() -> None:
    sink, summary = run("gaussian:max_std=1,prob=0.5", 300, ep_len=20, filter_noisy=True, **WIDE)
    # Only pi(s) actions are stored, and `steps` counts stored tuples, as in the original's
    # `while replay_buffer.size < size` loop.
    assert len(sink.transitions) == summary.steps == 300
    np.testing.assert_array_equal(sink.actions(), np.tile(POLICY_ACTION, (300, 1)))
    assert summary.filter and summary.env_steps == 300 + summary.noisy_steps
    assert summary.noisy_fraction == pytest.approx(0.5, abs=0.06)
    assert [t.index for t in sink.transitions] == list(range(300))
    # Each stored tuple is a real environment step: the fake state is [episode, env step, 1]
    # and every step adds 1 to the env step.
    for t in sink.transitions:
        np.testing.assert_array_equal(t.next_observation - t.observation, [0.0, 1.0, 0.0])
    # Stored tuples need not chain: a dropped noisy step lies between some consecutive ones.
    gaps = [b.observation[1] - a.next_observation[1] for a, b in zip(sink.transitions, sink.transitions[1:],
                                                                     strict=False) if a.episode == b.episode]
    assert min(gaps) == 0 and max(gaps) > 0
    data = summary.to_dict()
    assert data["filter"] is True and data["env_steps"] == summary.env_steps
    json.dumps(data)


def test_filter_stores_the_noise_free_subset_of_the_same_rollout() -> None:
    # The same seed takes the same environment steps in both modes; filtering only drops some.
    filtered, fs = run("gaussian:max_std=1,prob=0.6", 250, ep_len=30, seed=3, filter_noisy=True, **WIDE)
    full, ss = run("gaussian:max_std=1,prob=0.6", fs.env_steps, ep_len=30, seed=3, **WIDE)
    assert ss.noisy_steps == fs.noisy_steps and ss.episode_noise == fs.episode_noise
    assert fs.episode_returns == ss.episode_returns and fs.episode_lengths == ss.episode_lengths
    kept = [t for t in full.transitions if np.array_equal(t.action, POLICY_ACTION)]
    assert len(kept) == 250
    for a, b in zip(kept, filtered.transitions, strict=True):
        np.testing.assert_array_equal(a.observation, b.observation)
        np.testing.assert_array_equal(a.next_observation, b.next_observation)
        assert (a.reward, a.terminated, a.truncated) == (b.reward, b.terminated, b.truncated)


def test_filter_keeps_the_bag_consistent(tmp_path: Path) -> None:
    from dcur_ros.bag.reader import read_episodes
    from dcur_ros.bag.verify import verify_bag
    from dcur_ros.bag.writer import BagWriter

    # Episodes of 3 steps, each noisy with prob 0.7: many end on a dropped (noisy) step and
    # about a third have no stored tuple at all.
    provenance = {"dcur.env_id": "Fake-v0", "dcur.observation_dim": 3, "dcur.action_dim": 2,
                  "dcur.rollout_filter": True}
    with BagWriter(tmp_path / "bag", provenance) as bag:
        _, summary = run("gaussian:max_std=1,prob=0.7", 200, ep_len=3, seed=1, filter_noisy=True,
                         sink=bag, **WIDE)
    report = verify_bag(tmp_path / "bag")  # gap-free indices, episodes vs transitions
    assert report.ok, report.problems
    assert report.counts["/dcur/transitions"] == 200
    episodes = read_episodes(tmp_path / "bag")
    assert len(episodes) == summary.stored_episodes < summary.episodes  # empty episodes have no message
    assert [e.episode for e in episodes] == list(range(len(episodes)))
    assert any(e.terminated for e in episodes)  # stored terminal steps keep their flag
    assert any(not e.terminated and not e.truncated for e in episodes)  # the final step was dropped
    assert all(e.length <= 3 for e in episodes)
    stored_in_messages = sum(e.length for e in episodes)
    assert stored_in_messages + summary.unfinished_steps == 200


def test_filter_needs_noise_free_steps() -> None:
    with pytest.raises(DcurError, match="noisy at every step"):
        run("gaussian:max_std=0.5,prob=1", 10, filter_noisy=True)
    run("gaussian:max_std=0.5,prob=1", 10)  # storing every step is fine
    NoiseSpec.parse("uniform:max_prob=1").check_filterable()


def test_bad_arguments() -> None:
    env = FakeEnv(10)
    agent, rng, sink = FakeAgent(env.spec), np.random.default_rng(0), ListSink()
    noise = NoiseSpec.parse("uniform:max_prob=0.5")
    with pytest.raises(DcurError, match="steps must be positive"):
        rollout(agent, env, noise, 0, 100, rng, sink)
    with pytest.raises(DcurError, match="max_ep_len must be positive"):
        rollout(agent, env, noise, 10, 0, rng, sink)
    agent.spec = EnvSpec("Other-v0", 4, 2, (-1.0, -1.0), (1.0, 1.0), 100)
    with pytest.raises(DcurError, match="obs_dim"):
        rollout(agent, env, noise, 10, 100, rng, sink)


# ---------------------------------------------------------------- end to end


def dcur_rollout(*argv: str) -> int:
    """`dcur rollout ARGV` through `add_rollout_parser`, with the CLI's error handling."""
    parser = argparse.ArgumentParser(prog="dcur")
    add_rollout_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["rollout", *argv])
    try:
        return int(args.func(args) or 0)
    except DcurError:
        return 2


def test_teach_rollout_learn(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from dcur_ros.bag.reader import load_teacher_bag, read_episodes
    from dcur_ros.bag.verify import verify_bag

    teacher, data, again, student = (tmp_path / name for name in ("T", "D", "D2", "S"))
    assert main(["teach", "--in-process", "--env", "Pendulum-v1", "--epochs", "1", "--steps-per-epoch", "300",
                 "--set", "start_steps=100", "--set", "update_after=100", "--set", "hidden_sizes=16,16",
                 "--seed", "0", "--out", str(teacher)]) == 0
    noise = "gaussian:max_std=0.5,prob=0.9"
    rollout_args = ["--teacher", str(teacher), "--noise", noise, "--steps", "500", "--seed", "4",
                    "--no-filter"]
    assert dcur_rollout(*rollout_args, "--out", str(data)) == 0

    report = verify_bag(data / "bag")
    assert report.ok, report.problems
    assert report.counts["/dcur/transitions"] == 500 and report.counts["/dcur/episodes"] == 2
    bag = load_teacher_bag(data / "bag")
    prov = bag.provenance
    assert prov["dcur.env_id"] == "Pendulum-v1" and prov["dcur.seed"] == 4 and prov["dcur.algo"] == "td3"
    assert prov["dcur.max_episode_steps"] == 200  # as a teacher's bag records it (a Minari export reads it)
    assert prov["dcur.data_source"] == "rollout" and prov["dcur.noise"] == noise
    assert prov["dcur.teacher_run"] == str(teacher) and prov["dcur.producer"] == "in-process"
    assert prov["dcur.hyperparameters"]["train"]["steps_per_epoch"] == 300
    summary = json.loads((data / SUMMARY_FILE).read_text())
    episodes = read_episodes(data / "bag")
    assert summary["episodes"] == 2 and summary["noise"] == noise and summary["steps"] == 500
    assert summary["mean_return"] == pytest.approx(np.mean([e.episode_return for e in episodes]))
    assert len(summary["episode_noise"]) == 2 and all(0 <= s <= 0.5 for s in summary["episode_noise"])
    assert np.all(np.abs(bag.arrays.actions) <= 2.0)  # Pendulum's torque bound

    # An existing --out needs --overwrite; the teacher's own directory is never an --out.
    capsys.readouterr()
    assert dcur_rollout(*rollout_args, "--out", str(data)) == 2
    assert dcur_rollout(*rollout_args, "--out", str(teacher), "--overwrite") == 2
    assert dcur_rollout(*rollout_args[:3], "uniform:max_prob=2", *rollout_args[4:], "--out",
                        str(again)) == 2
    assert not again.exists()

    # The same seed gives the same transitions (also after --overwrite).
    again.mkdir()
    assert dcur_rollout(*rollout_args, "--out", str(again), "--overwrite") == 0
    other = load_teacher_bag(again / "bag").arrays
    for name in ("episode", "step", "observations", "actions", "rewards", "next_observations",
                 "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(bag.arrays, name), getattr(other, name), err_msg=name)

    # By default, as the original did, only the noise-free steps, 500 of them; the bag is
    # consistent and its actions are the deterministic policy's.
    filtered = tmp_path / "F"
    assert dcur_rollout(*rollout_args[:-1], "--out", str(filtered)) == 0
    report = verify_bag(filtered / "bag")
    assert report.ok, report.problems
    assert report.counts["/dcur/transitions"] == 500
    fbag = load_teacher_bag(filtered / "bag")
    assert fbag.provenance["dcur.rollout_filter"] == "true" and prov["dcur.rollout_filter"] == "false"
    fsummary = json.loads((filtered / SUMMARY_FILE).read_text())
    assert fsummary["filter"] is True and fsummary["steps"] == 500
    assert fsummary["env_steps"] == 500 + fsummary["noisy_steps"] and fsummary["noisy_fraction"] > 0.8
    from dcur_ros.results.policy_file import load_policy

    policy = load_policy(teacher)[0]
    pi = np.stack([policy.act(o, True, None) for o in fbag.arrays.observations])
    np.testing.assert_allclose(fbag.arrays.actions, pi, atol=1e-6)
    assert dcur_rollout(*rollout_args[:3], "gaussian:max_std=0.5,prob=1", *rollout_args[4:-1],
                        "--out", str(tmp_path / "never")) == 2
    assert not (tmp_path / "never").exists()

    # Students learn from it like from a teacher's logged history.
    assert main(["learn", "--in-process", "--bag", str(data), "--algo", "td3", "--curriculum", "all",
                 "--epochs", "1", "--steps-per-epoch", "400", "--set", "update_after=100",
                 "--set", "hidden_sizes=16,16", "--seed", "1", "--out", str(student)]) == 0
    config = json.loads((student / "config.json").read_text())
    assert config["teacher_size"] == 500
    assert config["teacher_provenance"]["dcur.data_source"] == "rollout"
