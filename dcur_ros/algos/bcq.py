"""Continuous BCQ (Fujimoto, Meger, Precup 2019), following github.com/sfujim/BCQ, for M members.

For each member, with the conditional VAE (E, D) of the behaviour policy, the
perturbation model xi_phi(s, a) = a + phi a_max tanh(MLP([s, a])) (clipped to the
bounds), critics Q1, Q2 and the targets of xi and Q:

    L_VAE = mean (D(s, z) - a)^2 + 0.5 KL(N(mu, sigma) || N(0, I)),  z = mu + sigma eps, (mu, sigma) = E(s, a)
    a_j'  = xi_targ(s', D(s', z_j)),  z_j ~ N(0, I) clipped to [-0.5, 0.5],  j = 1 .. n_sampled_actions
    y     = r + gamma (1 - d) max_j [lambda min_i Q_i,targ(s', a_j') + (1 - lambda) max_i Q_i,targ(s', a_j')]
    L_Q   = mean_B (Q1(s, a) - y)^2 + mean_B (Q2(s, a) - y)^2
    L_xi  = -mean_B Q1(s, xi(s, D(s, z))),   z as above
    targ <- (1 - tau) targ + tau online          (xi and Q)

Acting is Fujimoto's `BCQ.select_action` (DCUR's `spinup/teaching/train_batchRL_BCQ.py`
has the same): the state is repeated `n_act_samples` (100) times, the VAE decodes one
action per copy from a latent z ~ N(0, I) clipped to [-0.5, 0.5], the perturbation model
nudges each, and the action with the highest Q1 is taken. The latents are fresh at every
call, so the policy is stochastic even at test time: `deterministic` changes nothing and
`rngs` (the loop's numpy Generators) are not used. Member m's latents come from its own
`act_generators[m]`, seeded by `act_seed` apart from its update stream and saved in
`state_dict` (Fujimoto draws them from the global torch RNG): the same seed gives the same
actions, acting never moves the update stream, and a restored agent continues the stream.

Its deterministic policy for export (`BCQPolicy`) is the same selection with fixed latents:
n = `n_act_samples` draws z_1..z_n from `torch.Generator().manual_seed(latent_seed)`
(`randn(n, latent_dim).clamp(-0.5, 0.5)`), held as a constant of the graph, so the exported
policy is a function of the observation alone, the same in torch, TorchScript and onnxruntime.
Each z_i is decoded to a_i = D(s, z_i), perturbed to a_i' = xi(s, a_i), and the a_i' with the
highest Q1(s, a_i') is the action. (The run's own agent keeps drawing fresh latents, so its
actions differ from the export's by the latents' draw, not by the computation.)

The DCUR authors' BCQ student script departs from the paper in three ways that this
agent does not copy (docs/experiments.md): it bootstrapped only at terminal transitions
(`not_done = data['done']`), sampled the whole buffer instead of the curriculum's window,
and trained from iteration 0 instead of from t = update_after.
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
from dcur_ros.config import BCQConfig
from dcur_ros.transitions import EnvSpec


def act_seed(seed: int) -> int:
    """The seed of a BCQ member's latent generator: a 63-bit number derived from `seed`."""
    entropy = int(seed) & (2**64 - 1)  # SeedSequence takes non-negative integers
    state = np.random.SeedSequence(entropy, spawn_key=(0xBC9,)).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


class Perturbation(nn.Module):
    """BCQ's actor xi(s, a) of each member: a + phi * act_limit * tanh(MLP([s, a])), clipped."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int], act_limit: float, phi: float,
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden_sizes, act_dim]
        self.net = MemberMLP(sizes, mlp_activations(len(sizes) - 1, "relu", "tanh"), generators)
        self.act_limit = act_limit
        self.phi = phi

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        a = self.phi * self.act_limit * self.net(torch.cat([obs, act], dim=-1))
        return (act + a).clamp(-self.act_limit, self.act_limit)


class VAE(nn.Module):
    """BCQ's conditional VAE of each member, as Fujimoto's `BCQ.VAE`; the noise is passed in."""

    def __init__(self, obs_dim: int, act_dim: int, latent_dim: int, hidden_sizes: Sequence[int],
                 act_limit: float, generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        encoder = [obs_dim + act_dim, *hidden_sizes]
        decoder = [obs_dim + latent_dim, *reversed(hidden_sizes), act_dim]
        self.encoder = MemberMLP(encoder, mlp_activations(len(encoder) - 1, "relu", "relu"), generators)
        self.mean = MemberMLP([hidden_sizes[-1], latent_dim], ["identity"], generators)
        self.log_std = MemberMLP([hidden_sizes[-1], latent_dim], ["identity"], generators)
        self.decoder = MemberMLP(decoder, mlp_activations(len(decoder) - 1, "relu", "tanh"), generators)
        self.latent_dim = latent_dim
        self.act_limit = act_limit

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h = self.encoder(torch.cat([obs, act], dim=-1))
        mean = self.mean(h)
        # Fujimoto clamps log_std to [-4, 15] for stability.
        std = torch.exp(self.log_std(h).clamp(-4, 15))
        z = mean + std * noise
        return self.decode(obs, z), mean, std

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.act_limit * self.decoder(torch.cat([obs, z], dim=-1))


class _MemberMSE(torch.autograd.Function):
    """F.mse_loss(recon[m], target[m]) per member, with mse_loss's own backward arithmetic."""

    @staticmethod
    def forward(ctx: Any, recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        diff = recon - target
        ctx.save_for_backward(recon, target)
        return (diff * diff).mean(dim=tuple(range(1, recon.dim())))

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None]:
        recon, target = ctx.saved_tensors
        norm = 2.0 / recon[0].numel()
        return norm * (recon - target) * grad.reshape(-1, *([1] * (recon.dim() - 1))), None


class BCQPolicy(nn.Module):
    """BCQ's action selection over fixed latents (the module docstring says exactly what)."""

    def __init__(self, agent: BCQ, latents: torch.Tensor) -> None:
        super().__init__()
        self.vae = agent.vae
        self.actor = agent.actor
        self.critic = agent.critic
        self.register_buffer("latents", latents)

    def candidates(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The n perturbed candidates [batch, n, act_dim] of each observation and their Q1 [batch, n]."""
        n, latent_dim = self.latents.shape
        obs_dim = obs.shape[-1]
        # Shapes come from -1 and broadcasting, not from the batch size, so that the traced graph
        # takes any batch: every observation is paired with each of the n latents.
        state = obs.unsqueeze(1).expand(-1, n, -1).reshape(-1, obs_dim)
        z = (self.latents.unsqueeze(0) + torch.zeros_like(obs[:, :1]).unsqueeze(-1)).reshape(-1, latent_dim)
        state, z = state.unsqueeze(0), z.unsqueeze(0)
        candidates = self.actor(state, self.vae.decode(state, z))
        q1 = self.critic.q1(state, candidates).reshape(-1, n)
        return candidates.reshape(-1, n, candidates.shape[-1]), q1

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        candidates, q1 = self.candidates(obs)
        # argmax takes the first of equal maxima, as Fujimoto's `q1.argmax(0)`.
        index = q1.argmax(dim=1).reshape(-1, 1, 1).expand(-1, 1, candidates.shape[-1])
        return torch.gather(candidates, 1, index).squeeze(1)


class BCQ(MemberAgent):
    algo = "bcq"
    CHECKPOINTED = ("actor", "critic", "vae", "actor_targ", "critic_targ", "actor_optimizer",
                    "critic_optimizer", "vae_optimizer")

    def __init__(self, spec: EnvSpec, config: BCQConfig, seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(spec, config, seeds, device)
        obs_dim, act_dim, init = spec.observation_dim, spec.action_dim, init_generators(self.seeds)
        self.latent_dim = config.latent_dim or 2 * act_dim
        self.actor = Perturbation(obs_dim, act_dim, config.actor_hidden_sizes, self.act_limit, config.phi,
                                  init).to(device)
        self.critic = TwinQ(obs_dim, act_dim, config.critic_hidden_sizes, init).to(device)
        self.vae = VAE(obs_dim, act_dim, self.latent_dim, config.vae_hidden_sizes, self.act_limit,
                       init).to(device)
        self.actor_targ = freeze(copy.deepcopy(self.actor))
        self.critic_targ = freeze(copy.deepcopy(self.critic))
        self.actor_params = list(self.actor.parameters())
        self.polyak = MemberPolyak([*self.actor_targ.parameters(), *self.critic_targ.parameters()],
                                   [*self.actor_params, *self.critic.parameters()], self.members)
        self.actor_optimizer = MemberAdam(self.actor_params, config.actor_lr, self.members)
        self.critic_optimizer = MemberAdam(list(self.critic.parameters()), config.critic_lr, self.members)
        self.vae_optimizer = MemberAdam(list(self.vae.parameters()), config.vae_lr, self.members)
        # Fresh latents at every act call, as Fujimoto's select_action (see the module docstring).
        self.act_generators = [torch.Generator(device=self.device).manual_seed(act_seed(seed))
                               for seed in self.seeds]

    def latents(self, rows: int, members: Sequence[int] | None = None,
                generators: Sequence[torch.Generator] | None = None) -> torch.Tensor:
        """Fujimoto's decoder latents: N(0, 1) clipped to [-0.5, 0.5], (M, rows, latent_dim)."""
        return self.randn((rows, self.latent_dim), members, generators).clamp(-0.5, 0.5)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        n = self.config.n_act_samples
        with torch.no_grad():
            state = self.observations(obs).repeat(1, n, 1)  # (M, n, obs_dim)
            a = self.actor(state, self.vae.decode(state, self.latents(n, active, self.act_generators)))
            best = self.critic.q1(state, a).argmax(dim=1)
            return self.actions(a[torch.arange(self.members, device=self.device), best])

    def update(self, batch: Batch, step: int) -> None:
        cfg = self.config
        obs, act, obs2, rew, done = batch.obs, batch.act, batch.obs2, batch.rew, batch.done
        members, n = obs.shape[0], obs.shape[1]

        recon, mean, std = self.vae(obs, act, self.randn((n, self.latent_dim)))
        recon_loss = _MemberMSE.apply(recon, act)
        kl_loss = -0.5 * (1 + torch.log(std.square()) - mean.square() - std.square()).mean(dim=(1, 2))
        loss_vae = recon_loss + 0.5 * kl_loss
        self.vae_optimizer.zero_grad(set_to_none=True)
        loss_vae.sum().backward()
        self.vae_optimizer.step()

        with torch.no_grad():
            obs2_rep = torch.repeat_interleave(obs2, cfg.n_sampled_actions, dim=1)
            z = self.latents(n * cfg.n_sampled_actions)
            q_targ = self.critic_targ(obs2_rep, self.actor_targ(obs2_rep, self.vae.decode(obs2_rep, z)))
            q_targ = cfg.lmbda * q_targ.amin(dim=1) + (1.0 - cfg.lmbda) * q_targ.amax(dim=1)
            q_targ = q_targ.reshape(members, n, cfg.n_sampled_actions).amax(dim=2)
            backup = rew + (1 - done) * cfg.gamma * q_targ

        self.fit_critics(self.critic, self.critic_optimizer, obs, act, backup)

        with torch.no_grad():
            sampled = self.vae.decode(obs, self.latents(n))
        self.step_actors(self.actor_optimizer, -self.critic.q1(obs, self.actor(obs, sampled)).mean(dim=1))

        self.polyak.update(1.0 - cfg.tau)

    def _streams(self) -> dict[str, list[torch.Generator]]:
        return {"generators": self.generators, "act_generators": self.act_generators}

    def export_latents(self, seed: int) -> torch.Tensor:
        """The fixed latents of an export: n_act_samples draws of N(0, I) clipped to [-0.5, 0.5]."""
        generator = torch.Generator().manual_seed(int(seed))
        return torch.randn(self.config.n_act_samples, self.latent_dim, generator=generator).clamp(-0.5, 0.5)

    def policy(self, latent_seed: int = 0) -> nn.Module:
        return BCQPolicy(self, self.export_latents(latent_seed))

    def describe_policy(self, latent_seed: int = 0) -> dict[str, Any]:
        n = self.config.n_act_samples
        computes = (f"BCQ select_action with {n} fixed latents z ~ N(0, I) clipped to [-0.5, 0.5], drawn "
                    f"once with torch.Generator().manual_seed({latent_seed}): decode each, perturb each, "
                    "return the candidate with the highest Q1")
        return {"dcur.computes": computes, "dcur.bcq_latents": n, "dcur.bcq_latent_seed": int(latent_seed)}
