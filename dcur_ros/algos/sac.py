"""SAC, with the math of SpinningUp's PyTorch `sac` and fused twin critics.

Optionally the temperature is learned (Haarnoja et al. 2018b) towards an entropy
target of -act_dim; SpinningUp's default, and ours, keeps alpha = 0.2 fixed.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from dcur_ros.algos.nets import (
    SquashedGaussianActor,
    TwinQ,
    freeze,
    load_state_dicts,
    polyak_update,
    state_dicts,
    to_obs_tensor,
)
from dcur_ros.algos.td3 import make_adam
from dcur_ros.buffers import Batch
from dcur_ros.config import SACConfig
from dcur_ros.transitions import EnvSpec


class SACAgent:
    algo = "sac"
    CHECKPOINTED = ("actor", "critic", "critic_targ", "pi_optimizer", "q_optimizer")

    def __init__(self, spec: EnvSpec, config: SACConfig, seed: int) -> None:
        torch.manual_seed(seed)
        self.spec = spec
        self.config = config
        self.act_limit = spec.act_limit
        self.low = np.asarray(spec.action_low, dtype=np.float64)
        self.high = np.asarray(spec.action_high, dtype=np.float64)
        obs_dim, act_dim = spec.observation_dim, spec.action_dim
        self.actor = SquashedGaussianActor(obs_dim, act_dim, config.hidden_sizes, self.act_limit)
        self.critic = TwinQ(obs_dim, act_dim, config.hidden_sizes)
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_targ.parameters())
        self.pi_optimizer = make_adam(self.actor_params, config.lr)
        self.q_optimizer = make_adam(self.critic_params, config.lr)
        self.log_alpha = torch.tensor(float(np.log(config.alpha)) if config.alpha > 0 else 0.0,
                                      requires_grad=config.learn_alpha)
        self.alpha = config.alpha
        self.target_entropy = (
            float(-act_dim) if config.target_entropy is None else float(config.target_entropy)
        )
        self.alpha_optimizer = (
            torch.optim.Adam([self.log_alpha], lr=config.lr) if config.learn_alpha else None
        )

    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        # The Gaussian is sampled with torch's generator (seeded by the loop), as in SpinningUp.
        with torch.no_grad():
            a, _ = self.actor(to_obs_tensor(obs), deterministic=deterministic, with_logprob=False)
        return np.clip(a.numpy().astype(np.float64), self.low, self.high)

    def update(self, batch: Batch, step: int) -> dict[str, float]:
        cfg = self.config
        obs, act, obs2 = batch.obs, batch.act, batch.obs2
        rew, done = batch.rew.reshape(-1), batch.done.reshape(-1)
        alpha = self.alpha

        with torch.no_grad():
            a2, logp_a2 = self.actor(obs2)
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=0)
            backup = rew + cfg.gamma * (1 - done) * (q_pi_targ - alpha * logp_a2)

        q = self.critic(obs, act)  # (2, B): Q1 and Q2
        loss_q = (q - backup).square().mean(dim=1).sum()
        self.q_optimizer.zero_grad(set_to_none=True)
        loss_q.backward()
        self.q_optimizer.step()

        pi, logp_pi = self.actor(obs)
        q_pi = self.critic(obs, pi).amin(dim=0)
        loss_pi = (alpha * logp_pi - q_pi).mean()
        self.pi_optimizer.zero_grad(set_to_none=True)
        loss_pi.backward(inputs=self.actor_params)
        self.pi_optimizer.step()

        if self.alpha_optimizer is not None:
            loss_alpha = -(self.log_alpha * (logp_pi.detach() + self.target_entropy)).mean()
            self.alpha_optimizer.zero_grad(set_to_none=True)
            loss_alpha.backward()
            self.alpha_optimizer.step()
            self.alpha = float(self.log_alpha.detach().exp())

        polyak_update(self.target_params, self.critic_params, cfg.polyak)

        loss_q_value, q1, q2, loss_pi_value, log_pi = torch.stack(
            [loss_q.detach(), *q.detach().mean(dim=1), loss_pi.detach(), logp_pi.detach().mean()]
        ).tolist()
        return {"loss_q": loss_q_value, "q1": q1, "q2": q2, "loss_pi": loss_pi_value,
                "alpha": alpha, "log_pi": log_pi}

    def state_dict(self) -> dict[str, Any]:
        state = state_dicts(self, self.CHECKPOINTED)
        state.update(log_alpha=self.log_alpha.detach().clone(), alpha=self.alpha)
        if self.alpha_optimizer is not None:
            state["alpha_optimizer"] = self.alpha_optimizer.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, self.CHECKPOINTED)
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.alpha = float(state["alpha"])
        if self.alpha_optimizer is not None and "alpha_optimizer" in state:
            self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
