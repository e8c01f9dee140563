"""SAC (Haarnoja et al. 2018) with the math of SpinningUp's PyTorch `sac`, for M members.

For each member, with the squashed Gaussian policy pi, critics Q1, Q2 and their targets:

    a' ~ pi(. | s'),   y = r + gamma (1 - d) (min_i Q_i,targ(s', a') - alpha log pi(a' | s'))
    L_Q  = mean_B (Q1(s, a) - y)^2 + mean_B (Q2(s, a) - y)^2
    L_pi = mean_B (alpha log pi(a~ | s) - min_i Q_i(s, a~)),   a~ ~ pi(. | s) (reparametrised)
    targ <- polyak targ + (1 - polyak) online     (critics)

with a = act_limit tanh(u), u = mu(s) + sigma(s) xi, xi ~ N(0, I), and
log pi(a | s) = log N(u; mu, sigma) - sum_j 2 (log 2 - u_j - softplus(-2 u_j)), the
numerically stable tanh correction of the SAC paper's appendix C. Optionally the
temperature is learned (Haarnoja et al. 2018b), L_alpha = -log alpha (log pi + H_target)
with H_target = -act_dim; SpinningUp's default, and ours, keeps alpha = 0.2 fixed.

Member m's noise xi comes from its own generator (`generators[m]`), for acting and for
the updates alike. The members' losses are summed (see `dcur_ros.algos.td3`).
"""

from __future__ import annotations

import copy
import math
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
    member_softplus,
    mlp_activations,
)
from dcur_ros.buffers import Batch
from dcur_ros.config import SACConfig
from dcur_ros.transitions import EnvSpec

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


class SquashedGaussianActor(nn.Module):
    """SpinningUp's `SquashedGaussianMLPActor` of each member; `noise` (M, R, act) is its xi."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], act_limit: float,
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        sizes = [obs_dim, *hidden_sizes]
        self.net = MemberMLP(sizes, mlp_activations(len(sizes) - 1, "relu", "relu"), generators)
        self.mu_layer = MemberMLP([hidden_sizes[-1], act_dim], ["identity"], generators)
        self.log_std_layer = MemberMLP([hidden_sizes[-1], act_dim], ["identity"], generators)
        self.act_limit = act_limit

    def forward(self, obs: torch.Tensor, noise: torch.Tensor | None, with_logprob: bool = True,
                vector: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        net_out = self.net(obs, vector)
        mu = self.mu_layer(net_out, vector)
        log_std = torch.clamp(self.log_std_layer(net_out, vector), LOG_STD_MIN, LOG_STD_MAX)
        std = torch.exp(log_std)
        u = mu if noise is None else mu + std * noise
        logp = None
        if with_logprob:
            normal_logp = -((u - mu) / std) ** 2 / 2 - log_std - 0.5 * math.log(2 * math.pi)
            logp = normal_logp.sum(-1) - (2 * (math.log(2) - u - member_softplus(-2 * u))).sum(-1)
        return self.act_limit * torch.tanh(u), logp


class SACPolicy(nn.Module):
    """SAC's mean action, act_limit * tanh(mu(s)): the squashed Gaussian without its noise
    (SpinningUp's `deterministic=True`), of an agent of one member."""

    def __init__(self, agent: SAC) -> None:
        super().__init__()
        self.net = agent.actor.net
        self.mu_layer = agent.actor.mu_layer
        self.act_limit = float(agent.actor.act_limit)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.act_limit * torch.tanh(self.mu_layer(self.net(obs.unsqueeze(0)))).squeeze(0)


class SAC(MemberAgent):
    algo = "sac"
    CHECKPOINTED = ("actor", "critic", "critic_targ", "pi_optimizer", "q_optimizer")

    def __init__(self, spec: EnvSpec, config: SACConfig, seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(spec, config, seeds, device)
        obs_dim, act_dim, init = spec.observation_dim, spec.action_dim, init_generators(self.seeds)
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.hidden_sizes, self.act_limit,
                                           init).to(device)
        self.critic = TwinQ(obs_dim, act_dim, config.hidden_sizes, init).to(device)
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.polyak = MemberPolyak(list(self.critic_targ.parameters()), self.critic_params, self.members)
        self.pi_optimizer = MemberAdam(self.actor_params, config.lr, self.members)
        self.q_optimizer = MemberAdam(self.critic_params, config.lr, self.members)
        self.target_entropy = float(-act_dim if config.target_entropy is None else config.target_entropy)
        self.alpha: float | torch.Tensor = config.alpha
        self.log_alphas: list[torch.Tensor] = []
        self.alpha_optimizer = None
        if config.learn_alpha:
            # One 0-dim parameter per member: Adam's default (not fused) then updates each
            # exactly as a member's own optimizer would.
            start = float(np.log(config.alpha)) if config.alpha > 0 else 0.0
            self.log_alphas = [torch.tensor(start, device=self.device, requires_grad=True)
                               for _ in range(self.members)]
            self.alpha_optimizer = torch.optim.Adam(self.log_alphas, lr=config.lr)
            self.alpha = torch.full((self.members, 1), config.alpha, dtype=torch.float32, device=self.device)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        with torch.no_grad():
            noise = None if deterministic else self.randn((1, self.spec.action_dim), active)
            a, _ = self.actor(self.observations(obs), noise, with_logprob=False, vector=True)
            return self.actions(a[:, 0])

    def update(self, batch: Batch, step: int) -> None:
        cfg = self.config
        obs, act, obs2, rew, done = batch.obs, batch.act, batch.obs2, batch.rew, batch.done
        alpha = self.alpha
        noise_shape = (obs.shape[1], self.spec.action_dim)

        with torch.no_grad():
            a2, logp_a2 = self.actor(obs2, self.randn(noise_shape))
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=1)
            backup = rew + cfg.gamma * (1 - done) * (q_pi_targ - alpha * logp_a2)

        self.fit_critics(self.critic, self.q_optimizer, obs, act, backup)

        pi, logp_pi = self.actor(obs, self.randn(noise_shape))
        q_pi = self.critic(obs, pi).amin(dim=1)
        self.step_actors(self.pi_optimizer, (alpha * logp_pi - q_pi).mean(dim=1))

        if self.alpha_optimizer is not None:
            logp = logp_pi.detach()
            loss_alpha = torch.stack([-(log_alpha * (logp[m] + self.target_entropy)).mean()
                                      for m, log_alpha in enumerate(self.log_alphas)])
            self.alpha_optimizer.zero_grad(set_to_none=True)
            loss_alpha.sum().backward()
            self.alpha_optimizer.step()
            self.alpha = torch.stack([la.detach() for la in self.log_alphas]).exp()[:, None]

        self.polyak.update(cfg.polyak)

    def _extra_state(self) -> dict[str, Any]:
        if self.alpha_optimizer is None:
            return {}
        optimizer_states = [self.alpha_optimizer.state.get(la) for la in self.log_alphas]
        return {"alpha": self.alpha.detach().cpu().clone(),
                "log_alpha": [la.detach().cpu().clone() for la in self.log_alphas],
                "alpha_adam": [None if s is None else {k: v.detach().cpu().clone() for k, v in s.items()}
                               for s in optimizer_states]}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        if self.alpha_optimizer is None:
            return
        with torch.no_grad():
            for log_alpha, saved, adam in zip(self.log_alphas, state["log_alpha"], state["alpha_adam"],
                                              strict=True):
                log_alpha.copy_(saved)
                if adam is not None:
                    # torch's Adam (not fused) keeps `step` on the CPU, whatever the parameter's device.
                    self.alpha_optimizer.state[log_alpha] = {
                        k: v.clone() if k == "step" else v.clone().to(self.device) for k, v in adam.items()}
            self.alpha = state["alpha"].clone().to(self.device)

    def policy(self, latent_seed: int = 0) -> nn.Module:
        return SACPolicy(self)

    def describe_policy(self, latent_seed: int = 0) -> dict[str, Any]:
        return {"dcur.computes": "SAC mean action: act_limit * tanh(mu(observation)), no sampling"}
