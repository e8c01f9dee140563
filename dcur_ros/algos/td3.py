"""TD3, with the math of SpinningUp's PyTorch `td3` and fused twin critics.

Differences from SpinningUp are only in how the same computation is executed:
both critics run in one batched network, the actor's gradient is taken with
`backward(inputs=actor parameters)` instead of toggling `requires_grad` on the
critics, optimizers use the fused/foreach kernels, and the targets move with one
`_foreach_lerp_`.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch

from dcur_ros.algos.nets import (
    DeterministicActor,
    TwinQ,
    freeze,
    load_state_dicts,
    polyak_update,
    state_dicts,
    to_obs_tensor,
)
from dcur_ros.buffers import Batch
from dcur_ros.config import TD3Config
from dcur_ros.transitions import EnvSpec


def make_adam(params: list[torch.nn.Parameter], lr: float) -> torch.optim.Adam:
    """Adam as SpinningUp builds it, but with the single-kernel (fused) implementation."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class TD3Agent:
    algo = "td3"
    CHECKPOINTED = ("actor", "critic", "actor_targ", "critic_targ", "pi_optimizer", "q_optimizer")

    def __init__(self, spec: EnvSpec, config: TD3Config, seed: int) -> None:
        torch.manual_seed(seed)
        self.spec = spec
        self.config = config
        self.act_limit = spec.act_limit
        self.low = np.asarray(spec.action_low, dtype=np.float64)
        self.high = np.asarray(spec.action_high, dtype=np.float64)
        obs_dim, act_dim = spec.observation_dim, spec.action_dim
        self.actor = DeterministicActor(obs_dim, act_dim, config.hidden_sizes, self.act_limit)
        self.critic = TwinQ(obs_dim, act_dim, config.hidden_sizes)
        self.actor_targ = freeze(copy.deepcopy(self.actor))
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.online_params = self.actor_params + list(self.critic.parameters())
        self.target_params = list(self.actor_targ.parameters()) + list(self.critic_targ.parameters())
        self.pi_optimizer = make_adam(self.actor_params, config.pi_lr)
        self.q_optimizer = make_adam(list(self.critic.parameters()), config.q_lr)

    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        with torch.no_grad():
            a = self.actor(to_obs_tensor(obs)).numpy().astype(np.float64)
        if not deterministic:
            a = a + self.config.act_noise * rng.standard_normal(a.shape)
        return np.clip(a, self.low, self.high)

    def update(self, batch: Batch, step: int) -> dict[str, float]:
        cfg = self.config
        obs, act, obs2 = batch.obs, batch.act, batch.obs2
        rew, done = batch.rew.reshape(-1), batch.done.reshape(-1)

        with torch.no_grad():
            pi_targ = self.actor_targ(obs2)
            # Target policy smoothing: clipped noise on the target action.
            epsilon = (torch.randn_like(pi_targ) * cfg.target_noise).clamp_(-cfg.noise_clip, cfg.noise_clip)
            a2 = (pi_targ + epsilon).clamp_(-self.act_limit, self.act_limit)
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=0)
            backup = rew + cfg.gamma * (1 - done) * q_pi_targ

        q = self.critic(obs, act)  # (2, B): Q1 and Q2
        loss_q = (q - backup).square().mean(dim=1).sum()
        self.q_optimizer.zero_grad(set_to_none=True)
        loss_q.backward()
        self.q_optimizer.step()

        loss_q_value, q1, q2 = torch.stack([loss_q.detach(), *q.detach().mean(dim=1)]).tolist()
        info = {"loss_q": loss_q_value, "q1": q1, "q2": q2}
        if step % cfg.policy_delay == 0:
            loss_pi = -self.critic.q(0, obs, self.actor(obs)).mean()
            self.pi_optimizer.zero_grad(set_to_none=True)
            loss_pi.backward(inputs=self.actor_params)
            self.pi_optimizer.step()
            polyak_update(self.target_params, self.online_params, cfg.polyak)
            info["loss_pi"] = loss_pi.item()
        return info

    def state_dict(self) -> dict[str, Any]:
        return state_dicts(self, self.CHECKPOINTED)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, self.CHECKPOINTED)
