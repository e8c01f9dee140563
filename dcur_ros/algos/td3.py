"""TD3 (Fujimoto, van Hoof, Meger 2018) with the math of SpinningUp's PyTorch `td3`, for M members.

For each member, with actor mu, critics Q1, Q2 and their Polyak-averaged targets:

    a'(s') = clip(mu_targ(s') + clip(eps, -c, c), -a_max, a_max),   eps ~ N(0, sigma^2)
    y      = r + gamma (1 - d) min_i Q_i,targ(s', a'(s'))
    L_Q    = mean_B (Q1(s, a) - y)^2 + mean_B (Q2(s, a) - y)^2
    L_pi   = -mean_B Q1(s, mu(s))                 every `policy_delay` updates, then
    targ  <- polyak targ + (1 - polyak) online    (actor and critics)

and acting explores with a = clip(mu(s) + N(0, act_noise^2), low, high). Its deterministic
policy, what the test episodes act with and what `dcur export` writes, is mu(s) alone.

The members' losses are summed before each backward pass: member m's gradient is that
of its own loss, and Adam is element-wise, so one step is M independent TD3 steps
(`dcur_ros.algos.nets`). Differences from SpinningUp are only in how the same
computation runs: both critics in one batched network, the actor's gradient taken with
`backward(inputs=actor parameters)` instead of toggling `requires_grad` on the critics,
the fused Adam kernel, the targets moved with one `_foreach_lerp_`.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from dcur_ros.algos.agent import MemberAgent
from dcur_ros.algos.nets import (
    MemberAdam,
    MemberMLP,
    MemberPolyak,
    TwinQ,
    freeze,
    init_generators,
    mlp_activations,
)
from dcur_ros.buffers import Batch
from dcur_ros.config import TD3Config
from dcur_ros.transitions import EnvSpec


class DeterministicActor(nn.Module):
    """SpinningUp's `MLPActor` of each member: act_limit * tanh(MLP(s))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], act_limit: float,
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        sizes = [obs_dim, *hidden_sizes, act_dim]
        self.pi = MemberMLP(sizes, mlp_activations(len(sizes) - 1, "relu", "tanh"), generators)
        self.act_limit = act_limit

    def forward(self, obs: torch.Tensor, vector: bool = False) -> torch.Tensor:
        return self.act_limit * self.pi(obs, vector)


class TD3Policy(nn.Module):
    """TD3's deterministic actor, act_limit * tanh(MLP(s)), of an agent of one member."""

    def __init__(self, agent: TD3) -> None:
        super().__init__()
        self.actor = agent.actor

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(obs.unsqueeze(0)).squeeze(0)


class TD3(MemberAgent):
    algo = "td3"
    CHECKPOINTED = ("actor", "critic", "actor_targ", "critic_targ", "pi_optimizer", "q_optimizer")

    def __init__(self, spec: EnvSpec, config: TD3Config, seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(spec, config, seeds, device)
        obs_dim, act_dim, init = spec.observation_dim, spec.action_dim, init_generators(self.seeds)
        self.actor = DeterministicActor(obs_dim, act_dim, config.hidden_sizes, self.act_limit,
                                        init).to(device)
        self.critic = TwinQ(obs_dim, act_dim, config.hidden_sizes, init).to(device)
        self.actor_targ = freeze(copy.deepcopy(self.actor))
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.polyak = MemberPolyak([*self.actor_targ.parameters(), *self.critic_targ.parameters()],
                                   [*self.actor_params, *self.critic.parameters()], self.members)
        self.pi_optimizer = MemberAdam(self.actor_params, config.pi_lr, self.members)
        self.q_optimizer = MemberAdam(list(self.critic.parameters()), config.q_lr, self.members)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        with torch.no_grad():
            a = self.actor(self.observations(obs), vector=True)[:, 0].cpu().numpy().astype(np.float64)
        if not deterministic:
            for m in range(self.members) if active is None else active:
                a[m] = a[m] + self.config.act_noise * rngs[m].standard_normal(a[m].shape)
        return np.clip(a, self.low, self.high)

    def update(self, batch: Batch, step: int) -> None:
        cfg = self.config
        obs, act, obs2, rew, done = batch.obs, batch.act, batch.obs2, batch.rew, batch.done

        with torch.no_grad():
            pi_targ = self.actor_targ(obs2)
            # Target policy smoothing: clipped noise on the target action.
            epsilon = self.randn(pi_targ.shape[1:]) * cfg.target_noise
            epsilon = epsilon.clamp_(-cfg.noise_clip, cfg.noise_clip)
            a2 = (pi_targ + epsilon).clamp_(-self.act_limit, self.act_limit)
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=1)
            backup = rew + cfg.gamma * (1 - done) * q_pi_targ

        self.fit_critics(self.critic, self.q_optimizer, obs, act, backup)

        if step % cfg.policy_delay == 0:
            self.step_actors(self.pi_optimizer, -self.critic.q1(obs, self.actor(obs)).mean(dim=1))
            self.polyak.update(cfg.polyak)

    def policy(self, latent_seed: int = 0) -> nn.Module:
        return TD3Policy(self)

    def describe_policy(self, latent_seed: int = 0) -> dict[str, Any]:
        return {"dcur.computes": "TD3 actor: act_limit * tanh(MLP(observation))"}
