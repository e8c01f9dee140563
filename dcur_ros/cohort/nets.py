"""The networks of a cohort: the members' weights stacked along a leading member axis.

Each class here is built from the members' own single-agent modules (`dcur_ros.algos.nets`)
and copies their weights, so every member starts from exactly the weights its single
run would have. Layer l of member m keeps the layout of the single module: nn.Linear's
(out, in) for actors and VAEs, TwinQ's (in, out) for critics, and the batched matrix
products apply them the way the single agent's `addmm`/`mm`/`baddbmm` calls do.

Why the results equal the single agent's, op by op, on CPU: torch's CPU `bmm`/`baddbmm`
computes each member's product with the same BLAS gemm the single agent's `addmm` or
`mm` calls, except below `SMALL_GEMM` multiply-adds per matrix (a naive loop of its
own) and for weights with one row or column (addmm then takes a gemv-like kernel);
there `member_linear` and `member_matmul` call the single agent's op member by member.
Element-wise ops (ReLU, tanh, exp, log, clamp, arithmetic) and reductions over each
member's own contiguous block compute the same values wherever a member sits in the
stacked tensor; the one exception the agents use, `softplus` (vectorised body, scalar
tail), is applied member by member (`member_softplus`). On CUDA none of this is
attempted: results are close, not bitwise equal, to the single agent's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F  # noqa: N812 - the PyTorch convention
from torch import nn

from dcur_ros.algos.nets import LOG_STD_MAX, LOG_STD_MIN, TwinQ

SMALL_GEMM = 400
"""torch's CPU bmm loops naively when contraction * rows * cols of one matrix is below this."""

# In place on the fresh output of the layer's product: the same values as the out-of-place
# activations of the single agents, without another (M, B, width) tensor per layer.
_ACTIVATIONS: dict[type[nn.Module], Callable[[torch.Tensor], torch.Tensor] | None] = {
    nn.ReLU: torch.relu_,
    nn.Tanh: torch.tanh_,
    nn.Identity: None,
}


def _per_member(x: torch.Tensor, fan_in: int, fan_out: int) -> bool:
    """Whether CPU bmm would compute this product other than the single agent's addmm/mm.

    It does below SMALL_GEMM multiply-adds per matrix (a naive loop of its own) and for a
    vector-shaped weight (fan_in or fan_out 1, where addmm takes a gemv-like kernel).
    """
    return x.device.type == "cpu" and (x.shape[1] * fan_in * fan_out < SMALL_GEMM or 1 in (fan_in, fan_out))


def member_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                  vector: bool = False) -> torch.Tensor:
    """Member m's rows through its nn.Linear: x (M, R, in), weight (M, out, in), bias (M, 1, out).

    Equals `F.linear(x[m], weight[m], bias[m, 0])` for each m; with `vector`, equals the
    single agent's call on a 1-D observation (torch computes `mm` then adds the bias).
    """
    _, fan_out, fan_in = weight.shape
    if _per_member(x, fan_in, fan_out):
        # unbind, not x[m]: the backward of M selects would write M full-size zero tensors.
        if vector:
            return torch.stack([torch.mm(xm, wm.t()) for xm, wm in zip(x.unbind(0), weight.unbind(0),
                                                                        strict=True)]).add_(bias)
        return torch.stack([torch.addmm(bm[0], xm, wm.t()) for xm, wm, bm in zip(
            x.unbind(0), weight.unbind(0), bias.unbind(0), strict=True)])
    if vector:
        return torch.bmm(x, weight.transpose(1, 2)).add_(bias)
    return _BatchedLinear.apply(x, weight, bias)


class _BatchedLinear(torch.autograd.Function):
    """baddbmm(bias, x, weight^T) whose backward gives the weight gradient in weight's own layout.

    As nn.Linear's (addmm's) backward does: grad_w = g^T x, computed as (out, in) directly.
    baddbmm's own backward would compute x^T g and then copy it transposed into the
    gradient, a full pass over every weight of every member per update.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return torch.baddbmm(bias, x, weight.transpose(1, 2))

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        grad_x = torch.bmm(grad, weight) if ctx.needs_input_grad[0] else None
        grad_w = torch.bmm(grad.transpose(1, 2), x) if ctx.needs_input_grad[1] else None
        grad_b = grad.sum(1, keepdim=True) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b


def member_matmul(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """x (M, R, in) times weight (M, in, out) plus bias (M, 1, out): TwinQ.q's `addmm` per member."""
    _, fan_in, fan_out = weight.shape
    if _per_member(x, fan_in, fan_out):
        return torch.stack([torch.addmm(bm, xm, wm) for xm, wm, bm in zip(
            x.unbind(0), weight.unbind(0), bias.unbind(0), strict=True)])
    return torch.baddbmm(bias, x, weight)


def member_softplus(x: torch.Tensor) -> torch.Tensor:
    """F.softplus of each member's block on its own (on CPU its value depends on the position)."""
    if x.device.type != "cpu":
        return F.softplus(x)
    return torch.stack([F.softplus(xm) for xm in x.unbind(0)])


class StackedLinears(nn.Module):
    """M members' copies of one stack of nn.Linear layers, each followed by its activation.

    Built from one `nn.Sequential` (an `mlp`) or one `nn.Linear` per member.
    """

    def __init__(self, modules: Sequence[nn.Module]) -> None:
        super().__init__()
        layers = [_linear_layers(module) for module in modules]
        self.activations = [activation for _, activation in layers[0]]
        self.weights = nn.ParameterList(
            nn.Parameter(torch.stack([member[i][0].weight.detach() for member in layers]).clone())
            for i in range(len(layers[0])))
        self.biases = nn.ParameterList(
            nn.Parameter(torch.stack([member[i][0].bias.detach() for member in layers])[:, None, :].clone())
            for i in range(len(layers[0])))

    def forward(self, x: torch.Tensor, vector: bool = False) -> torch.Tensor:
        for weight, bias, activation in zip(self.weights, self.biases, self.activations, strict=True):
            x = member_linear(x, weight, bias, vector)
            if activation is not None:
                x = activation(x)
        return x

    def bindings(self, modules: Sequence[nn.Module]) -> list[Binding]:
        """How each stacked parameter maps onto the members' own parameters."""
        layers = [_linear_layers(module) for module in modules]
        out = []
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            out.append(Binding(weight, [member[i][0].weight for member in layers], lambda t, m: t[m]))
            out.append(Binding(bias, [member[i][0].bias for member in layers], lambda t, m: t[m, 0]))
        return out


Activation = Callable[[torch.Tensor], torch.Tensor] | None


def _linear_layers(module: nn.Module) -> list[tuple[nn.Linear, Activation]]:
    if isinstance(module, nn.Linear):
        return [(module, None)]
    children = list(module)
    layers = []
    for i, child in enumerate(children):
        if isinstance(child, nn.Linear):
            following = children[i + 1] if i + 1 < len(children) else nn.Identity()
            if type(following) not in _ACTIVATIONS:
                raise TypeError(f"unsupported activation {type(following).__name__}")
            layers.append((child, _ACTIVATIONS[type(following)]))
    return layers


class Binding:
    """A stacked parameter and the members' own parameters it holds (`take(tensor, m)` is member m's)."""

    def __init__(self, stacked: torch.Tensor, members: list[torch.Tensor],
                 take: Callable[[torch.Tensor, int], torch.Tensor]) -> None:
        self.stacked = stacked
        self.members = members
        self.take = take


class StackedTwinQ(nn.Module):
    """M members' TwinQ critics as one ensemble of 2M Q-functions, (in, out) layout as TwinQ.

    Rows 2m and 2m + 1 are member m's Q1 and Q2. `forward` gives (M, 2, B).
    """

    def __init__(self, critics: Sequence[TwinQ]) -> None:
        super().__init__()
        self.members = len(critics)
        self.weights = nn.ParameterList(
            nn.Parameter(torch.cat([c.weights[i].detach() for c in critics]).clone())
            for i in range(len(critics[0].weights)))
        self.biases = nn.ParameterList(
            nn.Parameter(torch.cat([c.biases[i].detach() for c in critics]).clone())
            for i in range(len(critics[0].biases)))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        members, rows = obs.shape[0], obs.shape[1]
        x = torch.cat([obs, act], dim=-1)
        h = x.unsqueeze(1).expand(members, 2, rows, x.shape[-1]).reshape(2 * members, rows, x.shape[-1])
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = h.relu_()
        return h.reshape(members, 2, rows)

    def q1(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Each member's Q1 alone, (M, B), as TwinQ.q(0, ...) computes it."""
        h = torch.cat([obs, act], dim=-1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = member_matmul(h, w[0::2], b[0::2])
            if i < last:
                h = h.relu_()
        return h.squeeze(-1)

    def bindings(self, critics: Sequence[TwinQ]) -> list[Binding]:
        out = []
        for i, (weight, bias) in enumerate(zip(self.weights, self.biases, strict=True)):
            out.append(Binding(weight, [c.weights[i] for c in critics], lambda t, m: t[2 * m: 2 * m + 2]))
            out.append(Binding(bias, [c.biases[i] for c in critics], lambda t, m: t[2 * m: 2 * m + 2]))
        return out


class StackedDeterministicActor(nn.Module):
    """DeterministicActor of M members: act_limit * tanh(MLP(s))."""

    def __init__(self, actors: Sequence[nn.Module]) -> None:
        super().__init__()
        self.pi = StackedLinears([a.pi for a in actors])
        self.act_limit = actors[0].act_limit

    def forward(self, obs: torch.Tensor, vector: bool = False) -> torch.Tensor:
        return self.act_limit * self.pi(obs, vector)

    def bindings(self, actors: Sequence[nn.Module]) -> list[Binding]:
        return self.pi.bindings([a.pi for a in actors])


class StackedGaussianActor(nn.Module):
    """SquashedGaussianActor of M members; `noise` (M, R, act) replaces its randn_like draw."""

    def __init__(self, actors: Sequence[nn.Module]) -> None:
        super().__init__()
        self.net = StackedLinears([a.net for a in actors])
        self.mu_layer = StackedLinears([a.mu_layer for a in actors])
        self.log_std_layer = StackedLinears([a.log_std_layer for a in actors])
        self.act_limit = actors[0].act_limit

    def forward(self, obs: torch.Tensor, noise: torch.Tensor | None, with_logprob: bool = True,
                vector: bool = False) -> tuple[torch.Tensor, torch.Tensor | None]:
        import math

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

    def bindings(self, actors: Sequence[nn.Module]) -> list[Binding]:
        return (self.net.bindings([a.net for a in actors])
                + self.mu_layer.bindings([a.mu_layer for a in actors])
                + self.log_std_layer.bindings([a.log_std_layer for a in actors]))


class StackedPerturbation(nn.Module):
    """BCQ's perturbation model of M members: a + phi * act_limit * tanh(MLP([s, a])), clipped."""

    def __init__(self, actors: Sequence[nn.Module]) -> None:
        super().__init__()
        self.net = StackedLinears([a.net for a in actors])
        self.act_limit = actors[0].act_limit
        self.phi = actors[0].phi

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        a = self.phi * self.act_limit * self.net(torch.cat([obs, act], dim=-1))
        return (act + a).clamp(-self.act_limit, self.act_limit)

    def bindings(self, actors: Sequence[nn.Module]) -> list[Binding]:
        return self.net.bindings([a.net for a in actors])


class StackedVAE(nn.Module):
    """BCQ's conditional VAE of M members; the latent noise is passed in (member streams)."""

    def __init__(self, vaes: Sequence[nn.Module]) -> None:
        super().__init__()
        self.encoder = StackedLinears([v.encoder for v in vaes])
        self.mean = StackedLinears([v.mean for v in vaes])
        self.log_std = StackedLinears([v.log_std for v in vaes])
        self.decoder = StackedLinears([v.decoder for v in vaes])
        self.latent_dim = vaes[0].latent_dim
        self.act_limit = vaes[0].act_limit

    def forward(self, obs: torch.Tensor, act: torch.Tensor,
                noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        h = self.encoder(torch.cat([obs, act], dim=-1))
        mean = self.mean(h)
        std = torch.exp(self.log_std(h).clamp(-4, 15))
        z = mean + std * noise
        return self.decode(obs, z), mean, std

    def decode(self, obs: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.act_limit * self.decoder(torch.cat([obs, z], dim=-1))

    def bindings(self, vaes: Sequence[nn.Module]) -> list[Binding]:
        return (self.encoder.bindings([v.encoder for v in vaes]) + self.mean.bindings([v.mean for v in vaes])
                + self.log_std.bindings([v.log_std for v in vaes])
                + self.decoder.bindings([v.decoder for v in vaes]))


def freeze(module: nn.Module) -> nn.Module:
    for p in module.parameters():
        p.requires_grad_(False)
    return module
