"""Networks shared by the agents: MLPs, a fused twin critic, and the actors.

The twin critic keeps both Q-networks' weights stacked along a leading ensemble
dimension, so one `baddbmm` per layer evaluates Q1 and Q2 together. It is initialised
exactly like two independent `nn.Linear` stacks, so it is the same model as two
SpinningUp `MLPQFunction`s, only with half the Python-level operations.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the PyTorch convention
from torch import nn

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0


def mlp(sizes: list[int], activation: type[nn.Module] = nn.ReLU,
        output_activation: type[nn.Module] = nn.Identity) -> nn.Sequential:
    """SpinningUp's `mlp`: Linear layers with `activation` between them."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        act = activation if i < len(sizes) - 2 else output_activation
        layers += [nn.Linear(sizes[i], sizes[i + 1]), act()]
    return nn.Sequential(*layers)


class TwinQ(nn.Module):
    """`n` Q-functions Q_i(s, a) = MLP_i([s, a]) evaluated with one batched matmul per layer.

    `forward` returns a (n, B) tensor: row i is Q_i on the batch.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], n: int = 2) -> None:
        super().__init__()
        sizes = [obs_dim + act_dim, *hidden_sizes, 1]
        self.n = n
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            # nn.Linear's default init (kaiming_uniform with a=sqrt(5)) is U(-1/sqrt(fan_in), ...).
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(nn.Parameter(torch.empty(n, fan_in, fan_out).uniform_(-bound, bound)))
            self.biases.append(nn.Parameter(torch.empty(n, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, act], dim=-1)
        h = x.unsqueeze(0).expand(self.n, *x.shape)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)

    def q(self, index: int, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q_index alone, shape (B,): what TD3's and BCQ's actor losses need."""
        h = torch.cat([obs, act], dim=-1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.addmm(b[index], h, w[index])
            if i < last:
                h = torch.relu(h)
        return h.squeeze(-1)

    def load_from_linears(self, critics: list[nn.Sequential]) -> None:
        """Copy the weights of `n` separate `mlp` critics (tests compare the two)."""
        with torch.no_grad():
            for i, critic in enumerate(critics):
                linears = [m for m in critic if isinstance(m, nn.Linear)]
                for layer, linear in enumerate(linears):
                    self.weights[layer][i].copy_(linear.weight.T)
                    self.biases[layer][i, 0].copy_(linear.bias)


class DeterministicActor(nn.Module):
    """SpinningUp's `MLPActor`: act_limit * tanh(MLP(s))."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], act_limit: float) -> None:
        super().__init__()
        self.pi = mlp([obs_dim, *hidden_sizes, act_dim], nn.ReLU, nn.Tanh)
        self.act_limit = act_limit

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.act_limit * self.pi(obs)


class SquashedGaussianActor(nn.Module):
    """SpinningUp's `SquashedGaussianMLPActor`: tanh of a Gaussian, with its log-prob."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], act_limit: float) -> None:
        super().__init__()
        self.net = mlp([obs_dim, *hidden_sizes], nn.ReLU, nn.ReLU)
        self.mu_layer = nn.Linear(hidden_sizes[-1], act_dim)
        self.log_std_layer = nn.Linear(hidden_sizes[-1], act_dim)
        self.act_limit = act_limit

    def forward(self, obs: torch.Tensor, deterministic: bool = False,
                with_logprob: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        net_out = self.net(obs)
        mu = self.mu_layer(net_out)
        log_std = torch.clamp(self.log_std_layer(net_out), LOG_STD_MIN, LOG_STD_MAX)
        std = torch.exp(log_std)
        u = mu if deterministic else mu + std * torch.randn_like(mu)
        logp = None
        if with_logprob:
            # Normal(mu, std).log_prob(u), then the tanh change of variables in the
            # numerically stable form of SpinningUp (appendix C of the SAC paper).
            normal_logp = -((u - mu) / std) ** 2 / 2 - log_std - 0.5 * math.log(2 * math.pi)
            logp = normal_logp.sum(-1) - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return self.act_limit * torch.tanh(u), logp


class Perturbation(nn.Module):
    """BCQ's actor xi(s, a): a + phi * act_limit * tanh(MLP([s, a])), clipped to the bounds."""

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: tuple[int, ...], act_limit: float,
                 phi: float) -> None:
        super().__init__()
        self.net = mlp([obs_dim + act_dim, *hidden_sizes, act_dim], nn.ReLU, nn.Tanh)
        self.act_limit = act_limit
        self.phi = phi

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        a = self.phi * self.act_limit * self.net(torch.cat([obs, act], dim=-1))
        return (act + a).clamp(-self.act_limit, self.act_limit)


class VAE(nn.Module):
    """BCQ's conditional VAE of the behaviour policy, as in Fujimoto's `BCQ.VAE`."""

    def __init__(self, obs_dim: int, act_dim: int, latent_dim: int, hidden_sizes: tuple[int, ...],
                 act_limit: float) -> None:
        super().__init__()
        self.encoder = mlp([obs_dim + act_dim, *hidden_sizes], nn.ReLU, nn.ReLU)
        self.mean = nn.Linear(hidden_sizes[-1], latent_dim)
        self.log_std = nn.Linear(hidden_sizes[-1], latent_dim)
        self.decoder = mlp([obs_dim + latent_dim, *reversed(hidden_sizes), act_dim], nn.ReLU, nn.Tanh)
        self.latent_dim = latent_dim
        self.act_limit = act_limit

    def forward(
        self, obs: torch.Tensor, act: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h = self.encoder(torch.cat([obs, act], dim=-1))
        mean = self.mean(h)
        # Fujimoto clamps log_std to [-4, 15] for stability.
        std = torch.exp(self.log_std(h).clamp(-4, 15))
        z = mean + std * torch.randn_like(std)
        return self.decode(obs, z), mean, std

    def decode(self, obs: torch.Tensor, z: torch.Tensor | None = None) -> torch.Tensor:
        if z is None:
            # Sampling from a clipped prior keeps decoded actions near the data (Fujimoto).
            z = torch.randn(obs.shape[0], self.latent_dim).clamp(-0.5, 0.5)
        return self.act_limit * self.decoder(torch.cat([obs, z], dim=-1))


def polyak_update(target: list[torch.Tensor], online: list[torch.Tensor], polyak: float) -> None:
    """target <- polyak * target + (1 - polyak) * online, in one foreach call."""
    with torch.no_grad():
        torch._foreach_lerp_(target, online, 1.0 - polyak)


def freeze(module: nn.Module) -> nn.Module:
    """Mark a target network's parameters as constants."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def to_obs_tensor(obs: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(obs, dtype=np.float32))


def state_dicts(owner: object, names: tuple[str, ...]) -> dict[str, Any]:
    """The `state_dict()` of each named network or optimizer of `owner`, by name (a checkpoint's parts)."""
    return {name: getattr(owner, name).state_dict() for name in names}


def load_state_dicts(owner: object, state: dict[str, Any], names: tuple[str, ...]) -> None:
    """Load each named network or optimizer of `owner` from its part of a checkpoint."""
    for name in names:
        getattr(owner, name).load_state_dict(state[name])
