"""TD3 gradient updates per second: our agent against a SpinningUp-style reference.

The reference below is SpinningUp's PyTorch TD3 update as SpinningUp writes it: an
`MLPActorCritic` with two separate `MLPQFunction`s, the critic optimizer built from an
`itertools.chain`, `requires_grad` toggling around the actor step, `.item()`/`.numpy()`
logging and a per-parameter polyak loop. Both run on the same minibatches, interleaved
in rounds, in one process; the ratio is ours / reference.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_td3_update.py [--updates 300] [--rounds 5]
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import time
from copy import deepcopy

import numpy as np
import torch
from torch import nn
from torch.optim import Adam

from benchkit import print_table_row
from dcur_ros.algos import make_agent
from dcur_ros.algos.agent import one_member
from dcur_ros.buffers import Batch
from dcur_ros.config import TD3Config
from dcur_ros.transitions import EnvSpec

OBS_DIM, ACT_DIM, BATCH = 11, 3, 100  # Hopper
MEASURES = "TD3 updates/s, this agent (one member of the member-axis TD3) against a SpinningUp-style update"


# ---------------------------------------------------------------- SpinningUp reference


def mlp(sizes, activation, output_activation=nn.Identity):
    layers = []
    for j in range(len(sizes) - 1):
        act = activation if j < len(sizes) - 2 else output_activation
        layers += [nn.Linear(sizes[j], sizes[j + 1]), act()]
    return nn.Sequential(*layers)


class MLPActor(nn.Module):
    def __init__(self, obs_dim, act_dim, hidden_sizes, activation, act_limit):
        super().__init__()
        pi_sizes = [obs_dim, *list(hidden_sizes), act_dim]
        self.pi = mlp(pi_sizes, activation, nn.Tanh)
        self.act_limit = act_limit

    def forward(self, obs):
        return self.act_limit * self.pi(obs)


class MLPQFunction(nn.Module):
    def __init__(self, obs_dim, act_dim, hidden_sizes, activation):
        super().__init__()
        self.q = mlp([obs_dim + act_dim, *list(hidden_sizes), 1], activation)

    def forward(self, obs, act):
        q = self.q(torch.cat([obs, act], dim=-1))
        return torch.squeeze(q, -1)


class MLPActorCritic(nn.Module):
    def __init__(self, obs_dim, act_dim, act_limit, hidden_sizes=(256, 256), activation=nn.ReLU):
        super().__init__()
        self.pi = MLPActor(obs_dim, act_dim, hidden_sizes, activation, act_limit)
        self.q1 = MLPQFunction(obs_dim, act_dim, hidden_sizes, activation)
        self.q2 = MLPQFunction(obs_dim, act_dim, hidden_sizes, activation)


class SpinningUpTD3:
    """The body of spinup/algos/pytorch/td3/td3.py (update only; logger as a list)."""

    def __init__(self, cfg: TD3Config, act_limit: float) -> None:
        self.cfg = cfg
        self.act_limit = act_limit
        self.ac = MLPActorCritic(OBS_DIM, ACT_DIM, act_limit, cfg.hidden_sizes)
        self.ac_targ = deepcopy(self.ac)
        for p in self.ac_targ.parameters():
            p.requires_grad = False
        # As in SpinningUp: a chain, which the optimizer consumes (so the freeze loops below
        # iterate over nothing; we keep that, it is how the reference behaves).
        self.q_params = itertools.chain(self.ac.q1.parameters(), self.ac.q2.parameters())
        self.pi_optimizer = Adam(self.ac.pi.parameters(), lr=cfg.pi_lr)
        self.q_optimizer = Adam(self.q_params, lr=cfg.q_lr)
        self.log: list[dict] = []

    def compute_loss_q(self, data: dict):
        o, a, r, o2, d = data["obs"], data["act"], data["rew"], data["obs2"], data["done"]
        q1 = self.ac.q1(o, a)
        q2 = self.ac.q2(o, a)
        with torch.no_grad():
            pi_targ = self.ac_targ.pi(o2)
            epsilon = torch.randn_like(pi_targ) * self.cfg.target_noise
            epsilon = torch.clamp(epsilon, -self.cfg.noise_clip, self.cfg.noise_clip)
            a2 = pi_targ + epsilon
            a2 = torch.clamp(a2, -self.act_limit, self.act_limit)
            q1_pi_targ = self.ac_targ.q1(o2, a2)
            q2_pi_targ = self.ac_targ.q2(o2, a2)
            q_pi_targ = torch.min(q1_pi_targ, q2_pi_targ)
            backup = r + self.cfg.gamma * (1 - d) * q_pi_targ
        loss_q1 = ((q1 - backup) ** 2).mean()
        loss_q2 = ((q2 - backup) ** 2).mean()
        loss_q = loss_q1 + loss_q2
        loss_info = dict(Q1Vals=q1.detach().numpy(), Q2Vals=q2.detach().numpy())
        return loss_q, loss_info

    def compute_loss_pi(self, data: dict):
        o = data["obs"]
        q1_pi = self.ac.q1(o, self.ac.pi(o))
        return -q1_pi.mean()

    def update(self, data: dict, timer: int) -> None:
        self.q_optimizer.zero_grad()
        loss_q, loss_info = self.compute_loss_q(data)
        loss_q.backward()
        self.q_optimizer.step()
        self.log.append(dict(LossQ=loss_q.item(), **loss_info))
        if timer % self.cfg.policy_delay == 0:
            for p in self.q_params:
                p.requires_grad = False
            self.pi_optimizer.zero_grad()
            loss_pi = self.compute_loss_pi(data)
            loss_pi.backward()
            self.pi_optimizer.step()
            for p in self.q_params:
                p.requires_grad = True
            self.log.append(dict(LossPi=loss_pi.item()))
            with torch.no_grad():
                for p, p_targ in zip(self.ac.parameters(), self.ac_targ.parameters(), strict=True):
                    p_targ.data.mul_(self.cfg.polyak)
                    p_targ.data.add_((1 - self.cfg.polyak) * p.data)


# ---------------------------------------------------------------- measurement


def make_batches(n: int, rng: np.random.Generator) -> list[Batch]:
    def f32(*shape: int) -> torch.Tensor:
        return torch.from_numpy(rng.standard_normal(shape).astype(np.float32))

    return [
        Batch(obs=f32(BATCH, OBS_DIM), act=f32(BATCH, ACT_DIM).clamp(-1, 1), rew=f32(BATCH),
              obs2=f32(BATCH, OBS_DIM), done=torch.from_numpy((rng.random(BATCH) < 0.01).astype(np.float32)))
        for _ in range(n)
    ]


def rate(update, batches: list[Batch]) -> float:
    start = time.perf_counter()
    for j, batch in enumerate(batches):
        update(batch, j)
    return len(batches) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--updates", type=int, default=300, help="updates per round and implementation")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    cfg = TD3Config()
    spec = EnvSpec("Hopper-like", OBS_DIM, ACT_DIM, (-1.0,) * ACT_DIM, (1.0,) * ACT_DIM, 1000)
    torch.manual_seed(0)
    ours = make_agent("td3", spec, cfg, seeds=[0])
    reference = SpinningUpTD3(cfg, act_limit=1.0)
    batches = make_batches(args.updates, np.random.default_rng(0))

    def reference_update(batch: Batch, j: int) -> None:
        data = {"obs": batch.obs, "act": batch.act, "rew": batch.rew, "obs2": batch.obs2, "done": batch.done}
        reference.update(data, j)
        reference.log.clear()

    def our_update(batch: Batch, j: int) -> None:
        ours.update(one_member(batch), j)  # a single run is an agent of one member

    rate(our_update, batches[:50])  # warm-up (allocator, Adam state)
    rate(reference_update, batches[:50])
    ours_rates, ref_rates = [], []
    for _ in range(args.rounds):
        ref_rates.append(rate(reference_update, batches))
        ours_rates.append(rate(our_update, batches))
    ours_rate, ref_rate = statistics.median(ours_rates), statistics.median(ref_rates)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, obs {OBS_DIM}, act {ACT_DIM}, "
          f"batch {BATCH}, hidden {cfg.hidden_sizes}, {args.rounds} rounds x {args.updates} updates (median)")
    print(f"reference (SpinningUp style): {ref_rate:8.1f} updates/s")
    print(f"ours (one member, M = 1):     {ours_rate:8.1f} updates/s")
    print(f"ratio ours / reference:       {ours_rate / ref_rate:8.2f}")
    print_table_row("bench_td3_update", MEASURES, f"ours / reference {ours_rate / ref_rate:.2f} "
                    f"({ours_rate:.0f} vs {ref_rate:.0f} updates/s)")


if __name__ == "__main__":
    main()
