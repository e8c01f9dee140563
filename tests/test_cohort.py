"""Student cohorts in one process: each member equals its single run (M = 1), bit for bit, on CPU.

Why bitwise (not just close): on CPU each member's batched matrix products use the same
gemm as the member alone (`dcur_ros.algos.nets` falls back to the M = 1 op per member where
torch's bmm would not), element-wise ops and per-member reductions give the same values
wherever a member sits, the position-dependent kernels (fused Adam, lerp, softplus) see
each member's block as its own tensor, and every random number a member draws comes from
its own stream, seeded with its seed. So a cohort of one gives exactly the single run's
CSVs, and so does every member of a larger cohort (TD3's case has five); these tests
assert exact equality (wall times aside). On a GPU the same code is only close (not
tested here).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F  # noqa: N812

from dcur_ros.algos.agent import resolve_device
from dcur_ros.algos.nets import TwinQ, init_generators, member_linear, member_matmul
from dcur_ros.cli import main
from dcur_ros.cohort.schedule import UnionSchedule, curricula_spec, parse_curricula, union_schedule
from dcur_ros.curriculum import Curriculum, CurriculumSchedule
from dcur_ros.errors import DcurError
from dcur_ros.grid import member_name, parse_seeds, split_curricula
from dcur_ros.launch import execute
from dcur_ros.results.runlog import read_progress
from dcur_ros.run import LearnCohort, LearnRun, run_from_dict
from tests.helpers.compare import same_run

torch.set_num_threads(1)

TINY = ["--epochs", "2", "--steps-per-epoch", "200", "--set", "update_after=100",
        "--set", "num_test_episodes=2", "--set", "max_ep_len=100"]
TEACHER = [*TINY, "--set", "start_steps=200", "--set", "hidden_sizes=32,32"]
STUDENT = ["epochs=2", "steps_per_epoch=200", "update_after=100", "num_test_episodes=2", "max_ep_len=100"]
NETS = {"td3": ["hidden_sizes=32,32"], "sac": ["hidden_sizes=32,32"],
        "bcq": ["actor_hidden_sizes=32,32", "critic_hidden_sizes=32,32", "vae_hidden_sizes=32,32",
                "n_act_samples=10"]}
# (curricula, seeds, online %, extra settings): TD3 plain with online steps; SAC with a
# learned temperature and time shaping; BCQ with the overlap diagnostic (its act latents).
CASES = {
    "td3": (["all", "scale:c=1.1", "add:p=150,f=50", "scale:c=2", "add:p=100,f=0"], [90], 10.0, []),
    "sac": (["scale:c=1.1"], [90, 91], 0.0, ["learn_alpha=true", "time_shaping_alpha=1.0",
                                             "time_predictor_epochs=1"]),
    "bcq": (["all", "add:p=150,f=50"], [90], 0.0, ["overlap_states=100", "overlap_epochs=2"]),
}


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cohort") / "teacher"
    # InvertedPendulum's episodes end when the pole falls: members' test episodes differ in length.
    assert main(["teach", "--in-process", "--env", "InvertedPendulum-v5", "--seed", "3", "--out", str(out),
                 *TEACHER]) == 0
    return out


def _overrides(algo: str) -> list[str]:
    return [*STUDENT, *NETS[algo], *CASES[algo][3]]


def _single(bag: Path, out: Path, algo: str, curriculum: str, seed: int) -> Path:
    online = CASES[algo][2]
    run = LearnRun.create(bag=bag, curriculum=curriculum, out=out, epochs=2, seed=seed, algo=algo,
                          online_percent=online, overrides=_overrides(algo), ros=False)
    assert execute(run, show_progress=False) == 0
    return out


@pytest.mark.parametrize("algo", ["td3", "sac", "bcq"])
def test_cohort_members_equal_their_single_runs(bag: Path, tmp_path: Path, algo: str) -> None:
    curricula, seeds, online, _ = CASES[algo]
    cohort = LearnCohort.create(bag=bag, curricula=curricula, seeds=seeds, out=tmp_path / "cohort", epochs=2,
                                algo=algo, online_percent=online, overrides=_overrides(algo), ros=False)
    assert len(cohort.members) == len(curricula) * len(seeds) >= 2
    assert execute(cohort, show_progress=False) == 0
    for member in cohort.members:
        single = _single(bag, tmp_path / "single" / member.out.name, algo, member.curriculum.spec,
                         member.seed)
        same_run(single, member.out)
        assert sorted(p.name for p in single.iterdir() if p.name in {"config.json", "progress.csv",
                                                                      "test_returns.csv", "policy.pt"}) == \
            sorted(p.name for p in member.out.iterdir() if p.suffix in {".json", ".csv", ".pt"})
    rows = [read_progress(m.out)[-1] for m in cohort.members]
    if algo == "td3":
        assert len(cohort.members) == 5
        assert {r["student_buffer_size"] for r in rows} == {(400 - 100) // 10}
    if algo == "bcq":
        assert rows[1]["window_low"] > 0 and rows[0]["window_low"] == 0, "each member has its own window"
        assert not math.isnan(rows[0]["overlap"])

    # A cohort of one is the single run.
    first = cohort.members[0]
    alone = LearnCohort(members=(first.replace(out=tmp_path / "alone" / "m"),), out=tmp_path / "alone",
                        ros=False)
    assert execute(alone, show_progress=False) == 0
    same_run(tmp_path / "single" / first.out.name, alone.members[0].out)


def test_the_cli_trains_a_cohort_and_one_value_each_is_a_single_run(bag: Path, tmp_path: Path) -> None:
    common = ["learn", "--in-process", "--bag", str(bag), *TINY, "--set", "hidden_sizes=32,32"]
    assert main([*common, "--seeds", "90,91", "--curriculum", "all,add:p=300,f=100", "--out",
                 str(tmp_path / "c")]) == 0
    names = sorted(p.name for p in (tmp_path / "c").iterdir() if p.is_dir())
    # The members, and the cohort's one checkpoint of them all (tests/test_student_checkpoint.py).
    assert names == ["add_p300_f100_s90", "add_p300_f100_s91", "all_s90", "all_s91", "checkpoint"]
    assert main([*common, "--seed", "91", "--curriculum", "add:p=300,f=100",
                 "--out", str(tmp_path / "s")]) == 0
    same_run(tmp_path / "s", tmp_path / "c" / "add_p300_f100_s91")
    cohort = run_from_dict(json.loads((tmp_path / "c" / "cohort.json").read_text()))
    assert isinstance(cohort, LearnCohort) and cohort.seeds == (90, 91, 90, 91)


def test_batched_products_equal_the_single_ops() -> None:
    rng = torch.Generator().manual_seed(0)
    for rows, fan_in, fan_out in [(100, 11, 256), (100, 256, 1), (1, 4, 32), (1, 256, 3), (1000, 17, 400),
                                  (100, 3, 2), (100, 750, 3), (100, 17, 2)]:
        members = 3
        w = torch.randn(members, fan_out, fan_in, generator=rng)
        b = torch.randn(members, fan_out, generator=rng)
        x = torch.randn(members, rows, fan_in, generator=rng)
        single = torch.stack([F.linear(x[m], w[m], b[m]) for m in range(members)])
        assert torch.equal(single, member_linear(x, w, b[:, None])), (rows, fan_in, fan_out)
        # The gradients, as each member alone (M = 1) computes them.
        grad = torch.randn(members, rows, fan_out, generator=rng)
        stacked = [t.clone().requires_grad_() for t in (x, w, b[:, None])]
        member_linear(*stacked).backward(grad)
        for m in range(members):
            alone = [t.clone().requires_grad_() for t in (x[m:m + 1], w[m:m + 1], b[m:m + 1, None])]
            member_linear(*alone).backward(grad[m:m + 1])
            for mine, its in zip(stacked, alone, strict=True):
                assert torch.equal(mine.grad[m], its.grad[0]), (rows, fan_in, fan_out, m)
        vector = torch.stack([F.linear(x[m, 0], w[m], b[m]) for m in range(members)])
        assert torch.equal(vector, member_linear(x[:, :1], w, b[:, None], vector=True)[:, 0])
        wt = w.transpose(1, 2).contiguous()
        q = torch.stack([torch.addmm(b[m][None], x[m], wt[m]) for m in range(members)])
        assert torch.equal(q, member_matmul(x, wt, b[:, None]))


def test_the_critics_last_layer_is_each_members_alone_and_has_the_right_gradient() -> None:
    members, rows = 20, 100
    critic = TwinQ(11, 3, (256, 256), init_generators(range(members)))
    rng = torch.Generator().manual_seed(1)
    obs, act = torch.randn(members, rows, 11, generator=rng), torch.rand(members, rows, 3, generator=rng)
    q = critic(obs, act)
    q.square().mean(dim=2).sum().backward()
    for m in (0, 7, members - 1):
        alone = TwinQ(11, 3, (256, 256), init_generators([m]))
        q_alone = alone(obs[m:m + 1], act[m:m + 1])
        assert torch.equal(q[m], q_alone[0])
        q_alone.square().mean(dim=2).sum().backward()
        for stacked, single in zip(critic.parameters(), alone.parameters(), strict=True):
            assert torch.equal(stacked.grad[2 * m:2 * m + 2], single.grad)
        # q1 differentiates into the action only: the critic's gradients stay as they were.
        before = [p.grad.clone() for p in alone.parameters()]
        pi = act[m:m + 1].clone().requires_grad_()
        alone.q1(obs[m:m + 1], pi).sum().backward()
        assert pi.grad is not None and pi.grad.abs().sum() > 0
        assert all(torch.equal(p.grad, b) for p, b in zip(alone.parameters(), before, strict=True))
    # Against autograd's own derivative of the same function, in float64.
    twin = TwinQ(5, 2, (8, 8), init_generators([0, 1])).double()
    x, a = torch.randn(2, 6, 5, dtype=torch.float64), torch.randn(2, 6, 2, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda *params: _twin_with(twin, params, x, a), tuple(
        p.detach().clone().requires_grad_() for p in twin.parameters()), atol=1e-9, rtol=1e-7)


def _twin_with(twin: TwinQ, params: tuple[torch.Tensor, ...], obs: torch.Tensor,
               act: torch.Tensor) -> torch.Tensor:
    """twin(obs, act) with its parameters replaced by `params` (for gradcheck)."""
    return torch.func.functional_call(twin, dict(zip(dict(twin.named_parameters()), params, strict=True)),
                                      (obs, act))


def test_the_cohort_sampler_draws_each_members_single_batch() -> None:
    from dcur_ros.buffers import MixedSampler, ReplayBuffer, TeacherData
    from dcur_ros.cohort.data import CohortSampler
    from dcur_ros.transitions import random_arrays

    teacher = TeacherData.from_arrays(random_arrays(500, 3, 1, seed=2))
    students = [None, ReplayBuffer(3, 1, 50), ReplayBuffer(3, 1, 50)]
    rows = random_arrays(20, 3, 1, seed=4)
    for i in range(20):
        students[1].add(rows.observations[i], rows.actions[i], rows.rewards[i], rows.next_observations[i],
                        False)
    windows = [(0, 400), (100, 300), (0, 0)]
    students[2].add(rows.observations[0], rows.actions[0], 1.0, rows.next_observations[0], True)
    sampler = CohortSampler(teacher, students, [np.random.default_rng(s) for s in (1, 2, 3)], 64,
                            torch.device("cpu"))
    singles = [MixedSampler(teacher, s, np.random.default_rng(seed)) for s, seed in zip(students, (1, 2, 3),
                                                                                      strict=True)]
    for _ in range(3):
        batch = sampler.upload(sampler.draw(windows))
        for m, single in enumerate(singles):
            expected, indices = single.sample(64, *windows[m])
            for name in ("obs", "act", "rew", "obs2", "done"):
                assert torch.equal(getattr(batch, name)[m], getattr(expected, name)), (m, name)
            assert np.array_equal(sampler.teacher_indices[m], indices)


def test_union_of_curricula() -> None:
    curricula = parse_curricula("scale:c=1.1;add:p=300,f=100;scale:c=1.1")
    assert [c.spec for c in curricula] == ["scale:c=1.1", "add:p=300,f=100"]
    assert curricula_spec(curricula) == "scale:c=1.1;add:p=300,f=100"
    assert isinstance(union_schedule(curricula[:1], 5000, 100, 50), CurriculumSchedule)
    union = union_schedule(curricula, 5000, 100, 50)
    assert isinstance(union, UnionSchedule)
    for t in (100, 149, 150, 1000, 4999):
        windows = union.windows_at(t)
        assert union.window_at(t) == (min(w[0] for w in windows), max(w[1] for w in windows))
        assert windows == [CurriculumSchedule(c, 5000, 100, 50).window_at(t) for c in curricula]
    assert union.window_at(1000) == (0, 1100)  # add: [700, 1100), scale: [0, 1100)


def test_seeds_curricula_and_names() -> None:
    assert parse_seeds("90-94") == (90, 91, 92, 93, 94)
    assert parse_seeds("90,91") == parse_seeds("90-91") == (90, 91)
    assert parse_seeds(7) == (7,)
    for bad in ("90-", "a", "94-90", "90,90"):
        with pytest.raises(DcurError):
            parse_seeds(bad)
    assert split_curricula("all,scale:c=1.1,add:p=800K,f=0") == ("all", "scale:c=1.1", "add:p=800K,f=0")
    assert split_curricula("add:f=50K; all") == ("add:f=50K", "all")
    assert member_name(Curriculum.parse("add:p=800K,f=0"), 90) == "add_p800K_f0_s90"


def test_cohort_description(bag: Path, tmp_path: Path) -> None:
    cohort = LearnCohort.create(bag=bag, curricula=["all", "scale:c=1.1"], seeds=[1, 2], out=tmp_path / "c",
                                epochs=2, overrides=STUDENT, ros=True)
    assert cohort.namespace.startswith("/dcur/c_")
    assert {m.namespace for m in cohort.members} == {cohort.namespace}
    assert {m.checkpoint_every for m in cohort.members} == {1}  # checkpointed over ROS too
    again = LearnCohort.from_dict(cohort.to_dict())
    assert again.members == cohort.members and again.device == "cpu"
    first, second = cohort.members[:2]
    for bad, message in [
        (dict(members=()), "at least one member"),
        (dict(members=(first, first.replace(online_percent=5.0))), "online_percent"),
        (dict(members=(first, second.replace(config=first.config.__class__(
            algo_name="td3", train=first.config.train, algo=first.config.algo.__class__(gamma=0.9))))),
         "hyperparameter"),
        (dict(members=(first, first)), "directories of their own"),
        (dict(members=(first,), device="gpu"), "device"),
        (dict(members=(first.replace(evaluation="concurrent"),)), "tests its members inline"),
    ]:
        with pytest.raises(DcurError, match=message):
            LearnCohort(out=tmp_path / "c", ros=False, **bad)


def test_a_single_run_is_a_cohort_of_one_in_its_own_directory(bag: Path, tmp_path: Path) -> None:
    run = LearnRun.create(bag=bag, curriculum="all", out=tmp_path / "s", epochs=2, seed=3,
                          overrides=STUDENT, ros=True, evaluation="concurrent", checkpoint_every=2,
                          resume=True, intruders="warn")
    single = LearnCohort.of_run(run)
    assert single.single and single.out == run.out and single.namespace == run.namespace
    assert (single.resume, single.checkpoint_every, single.intruders) == (True, 2, "warn")
    # The run's own evaluation stays; it resumes as the cohort does.
    assert single.members == (run,) and single.members[0].evaluation == "concurrent"
    assert not single.members[0].resume
    # One member in a directory of its own under the cohort's is a cohort, tested inline.
    member = run.replace(out=tmp_path / "s" / "m", evaluation="inline", resume=False,
                         intruders="fail")
    assert not LearnCohort(members=(member,), out=tmp_path / "s", ros=False).single
    with pytest.raises(DcurError, match="tests its members inline"):
        LearnCohort(members=(member.replace(evaluation="concurrent"),), out=tmp_path / "s", ros=False)


def test_devices() -> None:
    assert resolve_device("cpu").type == "cpu"
    if not torch.cuda.is_available():
        assert resolve_device("auto").type == "cpu"
        with pytest.raises(DcurError, match="no CUDA"):
            resolve_device("cuda")
    with pytest.raises(DcurError):
        resolve_device("tpu")


def test_a_sweep_groups_its_runs_into_cohorts(bag: Path, tmp_path: Path) -> None:
    from dcur_ros.run import cohort_groups

    def run(name: str, seed: int, online: float = 0.0, curriculum: str = "all") -> LearnRun:
        return LearnRun.create(bag=bag, curriculum=curriculum, out=tmp_path / name, epochs=2, seed=seed,
                               online_percent=online, overrides=STUDENT, ros=False)

    runs = [run("a", 1), run("b", 2, curriculum="scale:c=1.1"), run("c", 1, online=10.0), run("d", 3)]
    groups = cohort_groups(runs)
    assert [[r.out.name for r in group] for group in groups] == [["a", "b", "d"], ["c"]]
    cohort = LearnCohort(members=groups[0], out=tmp_path / "cohort", ros=True)
    assert cohort.namespace.startswith("/dcur/cohort_")
