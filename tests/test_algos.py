"""Unit tests of the agents and of the configuration overrides."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from dcur_ros.algos import make_agent
from dcur_ros.algos.agent import one_member
from dcur_ros.algos.nets import TwinQ, init_generators, mlp
from dcur_ros.buffers import Batch
from dcur_ros.config import (
    BCQConfig,
    RunConfig,
    SACConfig,
    TD3Config,
    TrainConfig,
    apply_overrides,
    to_dict,
)
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

torch.set_num_threads(1)

SPEC = EnvSpec("Hopper-like", 11, 3, (-1.0,) * 3, (1.0,) * 3, 1000)
PENDULUM = EnvSpec("Pendulum-like", 3, 1, (-2.0,), (2.0,), 200)
SMALL = {
    "td3": TD3Config(hidden_sizes=(32, 32)),
    "sac": SACConfig(hidden_sizes=(32, 32)),
    "bcq": BCQConfig(actor_hidden_sizes=(32, 32), critic_hidden_sizes=(32, 32), vae_hidden_sizes=(32, 32)),
}
ALGOS = tuple(SMALL)


def random_batch(spec: EnvSpec, n: int = 100, seed: int = 0) -> Batch:
    """A (1, n, ...) minibatch: the minibatch of an agent of one member."""
    g = torch.Generator().manual_seed(seed)
    high = spec.act_limit
    return one_member(Batch(
        obs=torch.randn(n, spec.observation_dim, generator=g),
        act=(torch.rand(n, spec.action_dim, generator=g) * 2 - 1) * high,
        rew=torch.randn(n, generator=g),
        obs2=torch.randn(n, spec.observation_dim, generator=g),
        done=(torch.rand(n, generator=g) < 0.1).float(),
    ))


def act1(agent, obs: np.ndarray, deterministic: bool, rng: np.random.Generator | None) -> np.ndarray:
    """The action of an agent of one member for one observation."""
    return agent.act(np.asarray(obs)[None], deterministic, [rng])[0]


@pytest.mark.parametrize("algo", ALGOS)
@pytest.mark.parametrize("spec", [SPEC, PENDULUM], ids=["hopper", "pendulum"])
def test_act_in_bounds_and_float64(algo: str, spec: EnvSpec) -> None:
    agent = make_agent(algo, spec, SMALL[algo], [0, 1])
    rngs = [np.random.default_rng(0), np.random.default_rng(1)]
    low, high = np.array(spec.action_low), np.array(spec.action_high)
    for deterministic in (True, False):
        for _ in range(20):
            obs = rngs[0].normal(size=(2, spec.observation_dim)) * 10
            a = agent.act(obs, deterministic, rngs)
            assert a.dtype == np.float64
            assert a.shape == (2, spec.action_dim)
            assert np.all(a >= low) and np.all(a <= high)


@pytest.mark.parametrize("algo", ["td3", "sac"])  # BCQ's policy is stochastic (see below)
def test_deterministic_act_is_deterministic(algo: str) -> None:
    agent = make_agent(algo, SPEC, SMALL[algo], [0])
    obs = np.linspace(-1, 1, SPEC.observation_dim)
    first = act1(agent, obs, True, np.random.default_rng(1))
    for seed in range(3):
        torch.manual_seed(seed + 100)
        np.testing.assert_array_equal(act1(agent, obs, True, np.random.default_rng(seed)), first)


def test_bcq_draws_fresh_latents_every_call_from_its_own_generator(monkeypatch: pytest.MonkeyPatch) -> None:
    # Fujimoto's select_action: vae.decode(state) samples z ~ N(0, 1) clipped to [-0.5, 0.5]
    # at every call, so two calls on the same state differ.
    agent = make_agent("bcq", SPEC, SMALL["bcq"], [0])
    obs = np.linspace(-1, 1, SPEC.observation_dim)
    start = agent.act_generators[0].get_state()
    update_stream = agent.generators[0].get_state()
    global_before = torch.get_rng_state()
    first = [act1(agent, obs, deterministic, None) for deterministic in (True, True, False)]
    assert not np.array_equal(first[0], first[1]) and not np.array_equal(first[1], first[2])
    assert torch.equal(torch.get_rng_state(), global_before)  # no global stream is drawn from
    assert torch.equal(agent.generators[0].get_state(), update_stream)  # nor the updates' stream
    # The same generator state gives the same actions, whatever the global torch seed or rng.
    agent.act_generators[0].set_state(start)
    torch.manual_seed(123)
    again = [act1(agent, obs, deterministic, np.random.default_rng(9))
             for deterministic in (True, False, True)]
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    # The same seed gives the same agent and the same stream; another seed another stream.
    twin, other = make_agent("bcq", SPEC, SMALL["bcq"], [0]), make_agent("bcq", SPEC, SMALL["bcq"], [1])
    np.testing.assert_array_equal(act1(twin, obs, True, None), first[0])
    assert not torch.equal(other.act_generators[0].get_state(), twin.act_generators[0].get_state())
    # The latents: n_act_samples fresh draws, clipped to [-0.5, 0.5].
    seen = []
    real_decode = agent.vae.decode

    def spy_decode(state, z):
        seen.append(z)
        return real_decode(state, z)

    monkeypatch.setattr(agent.vae, "decode", spy_decode)
    act1(agent, obs, True, None)
    act1(agent, obs, True, None)
    assert seen[0].shape == (1, agent.config.n_act_samples, agent.latent_dim)
    assert float(seen[0].abs().max()) <= 0.5 and not torch.equal(seen[0], seen[1])


def test_td3_exploration_noise_comes_from_rng() -> None:
    agent = make_agent("td3", SPEC, SMALL["td3"], [0])
    obs = np.zeros(SPEC.observation_dim)
    a1 = act1(agent, obs, False, np.random.default_rng(5))
    a2 = act1(agent, obs, False, np.random.default_rng(5))
    np.testing.assert_array_equal(a1, a2)
    assert not np.array_equal(a1, act1(agent, obs, True, np.random.default_rng(5)))


def test_same_seed_same_networks() -> None:
    a = make_agent("td3", SPEC, SMALL["td3"], [3])
    b = make_agent("td3", SPEC, SMALL["td3"], [3])
    obs = np.ones(SPEC.observation_dim)
    np.testing.assert_array_equal(act1(a, obs, True, None), act1(b, obs, True, None))


@pytest.mark.parametrize("algo", ALGOS)
def test_member_init_depends_only_on_its_seed(algo: str) -> None:
    alone = make_agent(algo, SPEC, SMALL[algo], [7]).state_dict()["parts"]["actor"]
    cohort = make_agent(algo, SPEC, SMALL[algo], [1, 7, 2]).member_state_dict(1)["parts"]["actor"]
    other = make_agent(algo, SPEC, SMALL[algo], [8]).state_dict()["parts"]["actor"]
    assert alone.keys() == cohort.keys()
    assert all(torch.equal(alone[key], cohort[key]) for key in alone)
    assert not all(torch.equal(alone[key], other[key]) for key in alone)


def test_td3_actor_starts_as_spinningups_with_the_same_seed() -> None:
    # SpinningUp's MLPActor after torch.manual_seed(seed): nn.Linear layers drawn in order.
    torch.manual_seed(5)
    reference = mlp([SPEC.observation_dim, 32, 32, SPEC.action_dim])
    agent = make_agent("td3", SPEC, SMALL["td3"], [5])
    linears = [m for m in reference if isinstance(m, torch.nn.Linear)]
    for layer, linear in enumerate(linears):
        assert torch.equal(agent.actor.pi.weights[layer][0], linear.weight)
        assert torch.equal(agent.actor.pi.biases[layer][0, 0], linear.bias)


def test_twin_critic_rows_are_each_members_q1_and_q2() -> None:
    critic = TwinQ(11, 3, (64, 64), init_generators([0, 1]))
    obs, act = torch.randn(2, 50, 11), torch.randn(2, 50, 3)
    q = critic(obs, act)
    assert q.shape == (2, 2, 50)
    for m in range(2):
        for i in range(2):
            h = torch.cat([obs[m], act[m]], dim=-1)
            for layer, (w, b) in enumerate(zip(critic.weights, critic.biases, strict=True)):
                h = h @ w[2 * m + i] + b[2 * m + i]
                if layer < len(critic.weights) - 1:
                    h = torch.relu(h)
            torch.testing.assert_close(q[m, i], h.squeeze(-1), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(critic.q1(obs, act)[m], q[m, 0], rtol=1e-5, atol=1e-5)


def test_twin_critic_init_matches_linear_scale() -> None:
    critic = TwinQ(11, 3, (256, 256), init_generators([0]))
    bound = 1 / math.sqrt(256)
    w = critic.weights[1]
    assert w.abs().max() <= bound and w.abs().max() > 0.95 * bound
    assert not torch.equal(w[0], w[1])  # the two critics are initialised independently


@pytest.mark.parametrize("algo", ALGOS)
def test_update_gives_finite_epoch_means(algo: str) -> None:
    agent = make_agent(algo, SPEC, SMALL[algo], [0])
    batch = random_batch(SPEC)
    for step in range(4):
        agent.update(batch, step)
    stats = agent.stats.take()
    assert len(stats) == 1
    for key in ("loss_q", "q1", "q2", "loss_pi"):
        assert math.isfinite(stats[0].mean(key)), key
    assert stats[0].counts["loss_q"] == 4
    assert stats[0].counts["loss_pi"] == (2 if algo == "td3" else 4)  # TD3's policy delay
    assert math.isnan(agent.stats.take()[0].mean("loss_q"))  # taken: the next epoch starts afresh


def test_td3_policy_delay_freezes_actor_and_targets() -> None:
    agent = make_agent("td3", SPEC, SMALL["td3"], [0])
    batch = random_batch(SPEC)
    actor_before = [p.clone() for p in agent.actor.parameters()]
    targ_before = [p.clone() for p in agent.critic_targ.parameters()]
    agent.update(batch, step=1)
    assert all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))
    assert all(torch.equal(a, b) for a, b in zip(targ_before, agent.critic_targ.parameters(), strict=True))
    agent.update(batch, step=2)
    assert not all(torch.equal(a, b) for a, b in zip(actor_before, agent.actor.parameters(), strict=True))


def test_sac_learned_alpha_moves() -> None:
    agent = make_agent("sac", SPEC, SACConfig(hidden_sizes=(32, 32), learn_alpha=True), [0])
    assert agent.target_entropy == -3.0
    batch = random_batch(SPEC)
    for step in range(3):
        agent.update(batch, step)
    assert float(agent.alpha[0, 0]) != pytest.approx(0.2, abs=1e-6)


@pytest.mark.parametrize("algo", ALGOS)
def test_state_dict_round_trip(algo: str) -> None:
    a = make_agent(algo, SPEC, SMALL[algo], [0])
    a.update(random_batch(SPEC), 0)
    b = make_agent(algo, SPEC, SMALL[algo], [1])
    b.load_state_dict(a.state_dict())
    obs = np.full(SPEC.observation_dim, 0.3)
    np.testing.assert_array_equal(act1(a, obs, True, None), act1(b, obs, True, None))
    a.update(random_batch(SPEC, seed=1), 1)
    b.update(random_batch(SPEC, seed=1), 1)
    np.testing.assert_array_equal(act1(a, obs, False, np.random.default_rng(2)),
                                  act1(b, obs, False, np.random.default_rng(2)))


@pytest.mark.parametrize("algo", ALGOS)
def test_member_state_is_the_state_of_that_member_alone(algo: str) -> None:
    config = SACConfig(hidden_sizes=(32, 32), learn_alpha=True) if algo == "sac" else SMALL[algo]
    cohort, alone = make_agent(algo, SPEC, config, [4, 9]), make_agent(algo, SPEC, config, [9])
    batch = random_batch(SPEC)
    both = Batch(*(torch.cat([x, x]) for x in (batch.obs, batch.act, batch.rew, batch.obs2, batch.done)))
    for step in range(3):
        cohort.update(both, step)
        alone.update(batch, step)
    restored = make_agent(algo, SPEC, config, [9])
    restored.load_state_dict(cohort.member_state_dict(1))
    for agent in (alone, restored):
        agent.update(batch, 3)
    obs = np.full(SPEC.observation_dim, 0.3)
    np.testing.assert_array_equal(act1(alone, obs, False, np.random.default_rng(2)),
                                  act1(restored, obs, False, np.random.default_rng(2)))


def test_old_and_foreign_agent_states_are_refused_in_one_line() -> None:
    agent = make_agent("td3", SPEC, SMALL["td3"], [0])
    old_single_agent = {"actor": {}, "critic": {}, "pi_optimizer": {}}
    with pytest.raises(DcurError, match=r"before TD3, SAC and BCQ had one implementation") as raised:
        agent.load_state_dict(old_single_agent)
    assert "\n" not in str(raised.value)
    with pytest.raises(DcurError, match="cannot load the state of 2 td3"):
        agent.load_state_dict(make_agent("td3", SPEC, SMALL["td3"], [0, 1]).state_dict())
    with pytest.raises(DcurError, match="cannot load the state of 1 sac"):
        agent.load_state_dict(make_agent("sac", SPEC, SMALL["sac"], [0]).state_dict())


def test_make_agent_errors() -> None:
    with pytest.raises(DcurError, match="unknown algorithm"):
        make_agent("ppo", SPEC, None, [0])
    with pytest.raises(DcurError, match="needs a TD3Config"):
        make_agent("td3", SPEC, SACConfig(), [0])
    with pytest.raises(DcurError, match="at least one member"):
        make_agent("td3", SPEC, None, [])
    asymmetric = EnvSpec("odd", 3, 1, (0.0,), (1.0,), 10)
    with pytest.raises(DcurError, match="symmetric"):
        make_agent("td3", asymmetric, None, [0])


# ---------------------------------------------------------------- configuration


def test_defaults_are_spinningup_and_fujimoto() -> None:
    td3 = TD3Config()
    assert (td3.hidden_sizes, td3.gamma, td3.polyak, td3.pi_lr, td3.q_lr, td3.batch_size) == (
        (256, 256), 0.99, 0.995, 1e-3, 1e-3, 100)
    assert (td3.act_noise, td3.target_noise, td3.noise_clip, td3.policy_delay) == (0.1, 0.2, 0.5, 2)
    sac = SACConfig()
    assert (sac.lr, sac.alpha, sac.learn_alpha, sac.batch_size) == (1e-3, 0.2, False, 100)
    bcq = BCQConfig()
    assert (bcq.phi, bcq.lmbda, bcq.n_sampled_actions, bcq.tau, bcq.vae_hidden_sizes) == (
        0.05, 0.75, 10, 0.005, (750, 750))
    train = TrainConfig()
    assert (train.steps_per_epoch, train.start_steps, train.update_after, train.update_every,
            train.num_test_episodes, train.max_ep_len) == (4000, 10000, 1000, 50, 10, 1000)


def test_overrides_parse_by_type() -> None:
    cfg = apply_overrides(TD3Config(), ["pi_lr=3e-4", "hidden_sizes=400,300", "batch_size=256",
                                        "policy_delay = 3"])
    assert cfg.pi_lr == 3e-4 and cfg.hidden_sizes == (400, 300) and cfg.batch_size == 256
    assert cfg.policy_delay == 3
    sac = apply_overrides(SACConfig(), ["learn_alpha=true", "target_entropy=-2.5"])
    assert sac.learn_alpha is True and sac.target_entropy == -2.5
    assert apply_overrides(sac, ["target_entropy=none"]).target_entropy is None


def test_overrides_on_run_config_with_and_without_prefix() -> None:
    run = RunConfig("td3", TrainConfig(), TD3Config())
    run = apply_overrides(run, ["epochs=3", "algo.gamma=0.9", "train.start_steps=500"])
    assert run.train.epochs == 3 and run.algo.gamma == 0.9 and run.train.start_steps == 500
    as_dict = to_dict(run)
    assert as_dict["algo"]["hidden_sizes"] == [256, 256] and as_dict["train"]["epochs"] == 3


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("nonsense=1", "unknown config key 'nonsense'"),
        ("batch_size=abc", "bad value 'abc' for batch_size"),
        ("batch_size=1.5", "bad value '1.5' for batch_size"),
        ("learn_alpha=maybe", "bad value 'maybe'"),
        ("gamma=1.5", "gamma must be in"),
        ("batch_size=0", "batch_size must be > 0"),
        ("no_equals_sign", "not of the form key=value"),
        ("epochs=0", "epochs must be > 0"),
        ("algo_name=sac", "cannot be overridden"),
        ("hidden_sizes=,", "bad value"),
    ],
)
def test_override_errors(override: str, message: str) -> None:
    run = RunConfig("sac", TrainConfig(), SACConfig())
    with pytest.raises(DcurError, match=message):
        apply_overrides(run, [override])


# ---------------------------------------------------------------- loop input checks


def _tiny_train() -> TrainConfig:
    return TrainConfig(epochs=1, steps_per_epoch=20, update_after=10, num_test_episodes=1, max_ep_len=5)


def test_student_rejects_teacher_data_with_wrong_dims() -> None:
    from dcur_ros.buffers import TeacherData
    from dcur_ros.cohort.data import InProcessCohortData
    from dcur_ros.curriculum import Curriculum, CurriculumSchedule
    from dcur_ros.learn import run_students
    from dcur_ros.sim import Simulator

    env = Simulator("Pendulum-v1", 0)
    agent = make_agent("td3", env.spec, SMALL["td3"], [0])
    schedule = CurriculumSchedule(Curriculum.parse("all"), n=10, start_step=10, refresh_every=50)

    def data(teacher: TeacherData) -> InProcessCohortData:
        return InProcessCohortData(teacher, [schedule])

    with pytest.raises(DcurError, match="obs_dim=4"):
        run_students(agent, [_tiny_train()], data(TeacherData(10, 4, 1)), None, 0.0, [env])
    with pytest.raises(DcurError, match="empty"):
        run_students(agent, [_tiny_train()], data(TeacherData(0, 3, 1)), None, 0.0, [env])
    with pytest.raises(DcurError, match="online percentage"):
        run_students(agent, [_tiny_train()], data(TeacherData(10, 3, 1)), [env], 150.0, [env])


def test_cli_refuses_existing_out_without_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from dcur_ros.cli import main

    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "something").write_text("x")
    argv = ["teach", "--in-process", "--env", "Pendulum-v1", "--epochs", "1", "--seed", "0",
            "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    assert "pass --overwrite" in capsys.readouterr().err
    assert main([*argv[:-2], "--out", str(tmp_path / "new"), "--set", "bogus=1"]) == 2
    assert "unknown config key 'bogus'" in capsys.readouterr().err


def test_checkpoints_and_policies_of_single_agents_are_refused_in_one_line(tmp_path: Path) -> None:
    from dcur_ros.results.policy_file import load_policy
    from dcur_ros.results.resume import (
        FORMATS,
        STATE_FILE,
        checkpoint_path,
        load_teacher_checkpoint,
        save_atomically,
    )

    old_agent = {"actor": {}, "critic": {}, "pi_optimizer": {}, "q_optimizer": {}}
    path = checkpoint_path(tmp_path)
    path.parent.mkdir(parents=True)
    assert path.name == STATE_FILE
    save_atomically(path, {"format": FORMATS["teacher"], "kind": "teacher", "epoch": 1, "agent": old_agent,
                           "loop": {}})
    with pytest.raises(DcurError, match="before TD3, SAC and BCQ had one implementation") as raised:
        load_teacher_checkpoint(tmp_path)
    assert "\n" not in str(raised.value)
    torch.save({"algo": "td3", "state_dict": old_agent}, tmp_path / "policy.pt")
    with pytest.raises(DcurError, match="before TD3, SAC and BCQ had one implementation") as raised:
        load_policy(tmp_path)
    assert "\n" not in str(raised.value)


def test_a_saved_policy_is_its_member_alone(tmp_path: Path) -> None:
    from dcur_ros.results.policy_file import load_policy, save_policy

    agent = make_agent("td3", SPEC, SMALL["td3"], [3, 4])
    batch = random_batch(SPEC)
    agent.update(Batch(*(torch.cat([x, x]) for x in (batch.obs, batch.act, batch.rew, batch.obs2,
                                                      batch.done))), 0)
    save_policy(tmp_path / "policy.pt", agent, 1, RunConfig("td3", TrainConfig(), SMALL["td3"]), SPEC)
    policy, spec, run_config = load_policy(tmp_path)
    assert (policy.algo, spec, run_config["algo_name"]) == ("td3", SPEC, "td3")
    assert policy.agent.members == 1 and policy.agent.seeds == (4,)
    obs = np.linspace(-1, 1, SPEC.observation_dim)
    both = agent.act(np.stack([obs, obs]), True, [None] * 2)
    np.testing.assert_array_equal(policy.act(obs, True, None), both[1])
    assert not np.array_equal(policy.act(obs, True, None), both[0])
