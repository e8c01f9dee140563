"""Continuous BCQ (Fujimoto, Meger, Precup 2019), following github.com/sfujim/BCQ.

Each update trains the VAE on the batch, the twin critics towards the soft clipped
double-Q target over `n_sampled_actions` decoded-and-perturbed actions per next state,
and the perturbation model to maximise Q1; both targets track with rate tau.

Acting is Fujimoto's `BCQ.select_action` (continuous_BCQ/BCQ.py; DCUR's
`spinup/teaching/train_batchRL_BCQ.py` has the same `select_action`): the state is
repeated `n_act_samples` (100) times, the VAE decodes one action per copy from a latent
z ~ N(0, I) clipped to [-0.5, 0.5], the perturbation model nudges each, and the action
with the highest Q1 is taken. `VAE.decode(state)` with no z draws those latents afresh at
*every* call, so BCQ's policy is stochastic even at test time; there is no separate
noise-free mode. This agent does the same: every `act` call draws fresh latents,
`deterministic` changes nothing (and `rng`, the loop's numpy Generator, is not used).
The latents come from the agent's own `torch.Generator`, seeded from the agent's seed
(through `numpy.random.SeedSequence`, so the stream differs from the global torch
stream that `torch.manual_seed(seed)` starts), and its state is part of `state_dict`:
the same seed gives the same actions in the same order, acting never moves the global
torch RNG that the updates draw from, and a restored agent continues the same stream.
(Fujimoto draws them from the global torch RNG; this project before decoded one fixed
set of latents for deterministic acting, a deterministic function of the state.)
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the PyTorch convention

from dcur_ros.algos.nets import (
    VAE,
    Perturbation,
    TwinQ,
    freeze,
    load_state_dicts,
    polyak_update,
    state_dicts,
    to_obs_tensor,
)
from dcur_ros.algos.td3 import make_adam
from dcur_ros.buffers import Batch
from dcur_ros.config import BCQConfig
from dcur_ros.transitions import EnvSpec


def act_seed(seed: int) -> int:
    """The seed of a BCQ agent's latent generator: a 63-bit number derived from `seed`."""
    entropy = int(seed) & (2**64 - 1)  # SeedSequence takes non-negative integers
    state = np.random.SeedSequence(entropy, spawn_key=(0xBC9,)).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


class BCQAgent:
    algo = "bcq"
    CHECKPOINTED = ("actor", "critic", "vae", "actor_targ", "critic_targ", "actor_optimizer",
                    "critic_optimizer", "vae_optimizer")

    def __init__(self, spec: EnvSpec, config: BCQConfig, seed: int) -> None:
        torch.manual_seed(seed)
        self.spec = spec
        self.config = config
        self.act_limit = spec.act_limit
        self.low = np.asarray(spec.action_low, dtype=np.float64)
        self.high = np.asarray(spec.action_high, dtype=np.float64)
        obs_dim, act_dim = spec.observation_dim, spec.action_dim
        latent_dim = config.latent_dim or 2 * act_dim
        self.actor = Perturbation(obs_dim, act_dim, config.actor_hidden_sizes, self.act_limit, config.phi)
        self.critic = TwinQ(obs_dim, act_dim, config.critic_hidden_sizes)
        self.vae = VAE(obs_dim, act_dim, latent_dim, config.vae_hidden_sizes, self.act_limit)
        self.actor_targ = freeze(copy.deepcopy(self.actor))
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.online_params = self.actor_params + list(self.critic.parameters())
        self.target_params = list(self.actor_targ.parameters()) + list(self.critic_targ.parameters())
        self.actor_optimizer = make_adam(self.actor_params, config.actor_lr)
        self.critic_optimizer = make_adam(list(self.critic.parameters()), config.critic_lr)
        self.vae_optimizer = make_adam(list(self.vae.parameters()), config.vae_lr)
        self.latent_dim = latent_dim
        # Fresh latents at every act call, as Fujimoto's select_action (see the module docstring).
        self.act_generator = torch.Generator().manual_seed(act_seed(seed))

    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    def act(self, obs: np.ndarray, deterministic: bool, rng: np.random.Generator) -> np.ndarray:
        """Fujimoto's select_action with fresh latents from `act_generator` (every call).

        `deterministic` and `rng` are unused: BCQ's policy is stochastic in both uses.
        """
        n = self.config.n_act_samples
        with torch.no_grad():
            state = to_obs_tensor(obs).reshape(1, -1).repeat(n, 1)
            z = torch.randn(n, self.latent_dim, generator=self.act_generator).clamp(-0.5, 0.5)
            a = self.actor(state, self.vae.decode(state, z))
            best = self.critic.q(0, state, a).argmax()
            action = a[best].numpy().astype(np.float64)
        return np.clip(action, self.low, self.high)

    def update(self, batch: Batch, step: int) -> dict[str, float]:
        cfg = self.config
        obs, act, obs2 = batch.obs, batch.act, batch.obs2
        rew, done = batch.rew.reshape(-1), batch.done.reshape(-1)
        n = obs.shape[0]

        recon, mean, std = self.vae(obs, act)
        recon_loss = F.mse_loss(recon, act)
        kl_loss = -0.5 * (1 + torch.log(std.square()) - mean.square() - std.square()).mean()
        loss_vae = recon_loss + 0.5 * kl_loss
        self.vae_optimizer.zero_grad(set_to_none=True)
        loss_vae.backward()
        self.vae_optimizer.step()

        with torch.no_grad():
            obs2_rep = torch.repeat_interleave(obs2, cfg.n_sampled_actions, dim=0)
            q_targ = self.critic_targ(obs2_rep, self.actor_targ(obs2_rep, self.vae.decode(obs2_rep)))
            q_targ = cfg.lmbda * q_targ.amin(dim=0) + (1.0 - cfg.lmbda) * q_targ.amax(dim=0)
            q_targ = q_targ.reshape(n, cfg.n_sampled_actions).amax(dim=1)
            backup = rew + (1 - done) * cfg.gamma * q_targ

        q = self.critic(obs, act)  # (2, B): Q1 and Q2
        loss_q = (q - backup).square().mean(dim=1).sum()
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss_q.backward()
        self.critic_optimizer.step()

        with torch.no_grad():
            sampled = self.vae.decode(obs)
        loss_pi = -self.critic.q(0, obs, self.actor(obs, sampled)).mean()
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss_pi.backward(inputs=self.actor_params)
        self.actor_optimizer.step()

        polyak_update(self.target_params, self.online_params, 1.0 - cfg.tau)

        loss_q_value, q1, q2, loss_pi_value, loss_vae_value = torch.stack(
            [loss_q.detach(), *q.detach().mean(dim=1), loss_pi.detach(), loss_vae.detach()]
        ).tolist()
        return {"loss_q": loss_q_value, "q1": q1, "q2": q2, "loss_pi": loss_pi_value,
                "loss_vae": loss_vae_value}

    def state_dict(self) -> dict[str, Any]:
        return {**state_dicts(self, self.CHECKPOINTED), "act_generator": self.act_generator.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_state_dicts(self, state, self.CHECKPOINTED)
        # Checkpoints from before fresh latents hold "eval_latents" instead; they keep this
        # agent's own stream.
        if "act_generator" in state:
            self.act_generator.set_state(state["act_generator"])
