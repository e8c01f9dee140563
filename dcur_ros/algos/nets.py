"""The building blocks of the agents, over a leading member axis of size M >= 1.

Every network holds M members' weights stacked along its first axis (as CORL's
`VectorizedLinear` does), and every member is initialised from its own seed: member m
draws its weights from `torch.Generator().manual_seed(seeds[m])` in the order in which
SpinningUp's modules draw them from the global generator after `torch.manual_seed(seed)`
(nn.Linear's kaiming-uniform weights, then its biases, layer after layer). So member m
of a cohort starts exactly where it starts when trained alone (M = 1), and where
SpinningUp's agent with that seed starts.

Layouts: `MemberMLP` keeps nn.Linear's (out, in) weights, (M, out, in); `TwinQ` keeps
both critics of each member in the (in, out) layout of a batched product, (2M, in, out),
rows 2m and 2m + 1 being member m's Q1 and Q2.

Why member m's results do not depend on M, op by op, on CPU: torch's CPU `bmm`/`baddbmm`
computes each member's product with the BLAS gemm that `addmm`/`mm` call for that member
alone, except below `SMALL_GEMM` multiply-adds per matrix (a naive loop of its own) and
for weights with one row or column (addmm takes a gemv-like kernel), and the weight
gradient of layers with fewer than `THIN` outputs; there `member_linear`,
`member_matmul` and the weight gradient call the M = 1 op member by member, and for M = 1
they always do (`addmm` on the squeezed weight, faster than a batched call of one).
Element-wise ops and reductions over each member's own block give the same values
wherever the block sits; the kernels whose result depends on the position in the tensor
(fused Adam and lerp: a vectorised body with a scalar tail; softplus) are handed each
member's block as a tensor of its own (`MemberAdam`, `MemberPolyak`, `member_softplus`).
This holds for torch's CPU kernels as of torch 2.13 with one thread. On CUDA none of it
is attempted: a GPU cohort is a valid run of the same algorithm, close to but not
bitwise equal to the CPU runs.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence

import torch
import torch.nn.functional as F  # noqa: N812 - the PyTorch convention
from torch import nn

SMALL_GEMM = 400
"""torch's CPU bmm loops naively when contraction * rows * cols of one matrix is below this."""

THIN = 4
"""CPU bmm's weight gradient g^T x can round otherwise than mm's for layers of 2 or 3 outputs (BCQ's
decoder, for small action spaces): below this many outputs it is taken member by member."""

Activation = Callable[[torch.Tensor], torch.Tensor] | None

# In place on the fresh output of the layer's product: the same values as out-of-place
# activations, without another (M, B, width) tensor per layer.
ACTIVATIONS: dict[str, Activation] = {"relu": torch.relu_, "tanh": torch.tanh_, "identity": None}


def mlp(sizes: list[int], activation: type[nn.Module] = nn.ReLU,
        output_activation: type[nn.Module] = nn.Identity) -> nn.Sequential:
    """SpinningUp's `mlp` of one network (the appendix's small predictors use it)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        act = activation if i < len(sizes) - 2 else output_activation
        layers += [nn.Linear(sizes[i], sizes[i + 1]), act()]
    return nn.Sequential(*layers)


def init_generators(seeds: Sequence[int]) -> list[torch.Generator]:
    """One CPU generator per member, seeded with its seed: where its initial weights come from."""
    return [torch.Generator().manual_seed(int(seed)) for seed in seeds]


def _linear_init(weight: torch.Tensor, bias: torch.Tensor, generator: torch.Generator) -> None:
    """nn.Linear.reset_parameters on one member's (out, in) weight and (out,) or (1, out) bias."""
    nn.init.kaiming_uniform_(weight, a=math.sqrt(5), generator=generator)
    bound = 1.0 / math.sqrt(weight.shape[1])
    nn.init.uniform_(bias, -bound, bound, generator=generator)


def _per_member(x: torch.Tensor, fan_in: int, fan_out: int) -> bool:
    """Whether CPU bmm would compute this product otherwise than each member's own op (docstring)."""
    return x.device.type == "cpu" and (x.shape[1] * fan_in * fan_out < SMALL_GEMM or 1 in (fan_in, fan_out))


def member_linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor,
                  vector: bool = False) -> torch.Tensor:
    """Member m's rows through its linear layer: x (M, R, in), weight (M, out, in), bias (M, 1, out).

    Equals `F.linear(x[m], weight[m], bias[m, 0])` for each m; with `vector` (acting on one
    observation per member) it equals `F.linear` on a 1-D input (`mm`, then the bias added).
    """
    members, fan_out, fan_in = weight.shape
    if members == 1:
        # squeeze, not x[0] or unbind: views whose backward copies nothing.
        if vector:
            return torch.mm(x.squeeze(0), weight.squeeze(0).t()).add_(bias.squeeze(0)).unsqueeze(0)
        return F.linear(x.squeeze(0), weight.squeeze(0), bias.reshape(-1)).unsqueeze(0)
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

    As addmm's backward does: grad_w = g^T x, computed as (out, in) directly. baddbmm's own
    backward would compute x^T g and then copy it transposed, a full pass over every weight.
    """

    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return torch.baddbmm(bias, x, weight.transpose(1, 2))

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        x, weight = ctx.saved_tensors
        grad_x = torch.bmm(grad, weight) if ctx.needs_input_grad[0] else None
        grad_w = None
        if ctx.needs_input_grad[1]:
            if grad.device.type == "cpu" and weight.shape[1] < THIN:
                grad_w = torch.stack([torch.mm(gm.t(), xm) for gm, xm in zip(grad.unbind(0), x.unbind(0),
                                                                             strict=True)])
            else:
                grad_w = torch.bmm(grad.transpose(1, 2), x)
        grad_b = grad.sum(1, keepdim=True) if ctx.needs_input_grad[2] else None
        return grad_x, grad_w, grad_b


def member_matmul(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """x (M, R, in) times weight (M, in, out) plus bias (M, 1, out), member by member where needed."""
    members, fan_in, fan_out = weight.shape
    if members == 1:
        return torch.addmm(bias.squeeze(0), x.squeeze(0), weight.squeeze(0)).unsqueeze(0)
    if _per_member(x, fan_in, fan_out):
        return torch.stack([torch.addmm(bm, xm, wm) for xm, wm, bm in zip(
            x.unbind(0), weight.unbind(0), bias.unbind(0), strict=True)])
    return torch.baddbmm(bias, x, weight)


def member_softplus(x: torch.Tensor) -> torch.Tensor:
    """F.softplus of each member's block on its own (on CPU its value depends on the position)."""
    if x.device.type != "cpu" or x.shape[0] == 1:
        return F.softplus(x)
    return torch.stack([F.softplus(xm) for xm in x.unbind(0)])


class MemberMLP(nn.Module):
    """M members' copies of SpinningUp's `mlp(sizes, activation, output_activation)`.

    `activations` names each layer's activation ("relu", "tanh", "identity").
    """

    def __init__(self, sizes: Sequence[int], activations: Sequence[str],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        members = len(generators)
        self.activations = [ACTIVATIONS[name] for name in activations]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            weight, bias = torch.empty(members, fan_out, fan_in), torch.empty(members, 1, fan_out)
            for m, generator in enumerate(generators):
                _linear_init(weight[m], bias[m], generator)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))

    def forward(self, x: torch.Tensor, vector: bool = False) -> torch.Tensor:
        layers = zip(self.weights, self.biases, self.activations, strict=True)
        if self.weights[0].shape[0] == 1:
            # One member: member_linear's M = 1 ops, with x squeezed once for the whole network rather
            # than at every layer (at these sizes a view costs about what a small kernel does).
            h = x.squeeze(0)
            for weight, bias, activation in layers:
                if vector:
                    h = torch.mm(h, weight.squeeze(0).t()).add_(bias.squeeze(0))
                else:
                    h = F.linear(h, weight.squeeze(0), bias.reshape(-1))
                if activation is not None:
                    h = activation(h)
            return h.unsqueeze(0)
        for weight, bias, activation in layers:
            x = member_linear(x, weight, bias, vector)
            if activation is not None:
                x = activation(x)
        return x


def mlp_activations(layers: int, hidden: str, output: str) -> list[str]:
    return [hidden] * (layers - 1) + [output]


class TwinQ(nn.Module):
    """Each member's Q1 and Q2, Q_i(s, a) = MLP_i([s, a]), as one ensemble of 2M networks.

    Initialised as two SpinningUp `MLPQFunction`s per member. `forward` gives (M, 2, B),
    `q1` member by member's Q1 alone (M, B), what TD3's and BCQ's actor losses need.
    """

    def __init__(self, obs_dim: int, act_dim: int, hidden_sizes: Sequence[int],
                 generators: Sequence[torch.Generator]) -> None:
        super().__init__()
        members = len(generators)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise([obs_dim + act_dim, *hidden_sizes, 1]):
            bound = 1.0 / math.sqrt(fan_in)
            weight, bias = torch.empty(2 * members, fan_in, fan_out), torch.empty(2 * members, 1, fan_out)
            for m, generator in enumerate(generators):
                weight[2 * m: 2 * m + 2].uniform_(-bound, bound, generator=generator)
                bias[2 * m: 2 * m + 2].uniform_(-bound, bound, generator=generator)
            self.weights.append(nn.Parameter(weight))
            self.biases.append(nn.Parameter(bias))

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        members, rows = obs.shape[0], obs.shape[1]
        x = torch.cat([obs, act], dim=-1)
        h = x.unsqueeze(1).expand(members, 2, rows, x.shape[-1]).reshape(2 * members, rows, x.shape[-1])
        *hidden, (w_out, b_out) = zip(self.weights, self.biases, strict=True)
        for w, b in hidden:
            h = torch.baddbmm(b, h, w).relu_()
        return _OneOutput.apply(h, w_out, b_out).reshape(members, 2, rows)

    def q1(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Each member's Q1 (M, B) with the critic's weights held constant, as actor losses need them."""
        h = torch.cat([obs, act], dim=-1)
        *hidden, (w_out, b_out) = zip(self.weights, self.biases, strict=True)
        for w, b in hidden:
            h = member_matmul(h, w[0::2].detach(), b[0::2].detach()).relu_()
        return _OneOutput.apply(h, w_out[0::2].detach(), b_out[0::2].detach()).squeeze(-1)


class _OneOutput(torch.autograd.Function):
    """h (G, R, in) @ w (G, in, 1) + b (G, 1, 1), the critics' last layer, without bmm.

    CPU bmm with one output column (or a one-column operand in its backward) runs 3-20
    times slower than the same arithmetic as a broadcast product and a sum, or as a
    product with one output row: forward sum(h * w^T), backward g w^T and g^T h. Every
    row's sum and every member's g^T h are computed alike whatever G is, so member m's
    Q values do not depend on M.
    """

    @staticmethod
    def forward(ctx, h: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(h, weight)
        return (h * weight.transpose(1, 2)).sum(-1, keepdim=True).add_(bias)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, ...]:
        h, weight = ctx.saved_tensors
        grad = grad.contiguous()  # a mean's gradient arrives expanded (stride 0), which bmm handles slowly
        grad_h = grad * weight.transpose(1, 2) if ctx.needs_input_grad[0] else None
        # (G, 1, in) and (G, in, 1) share one memory layout: the view is weight's own.
        grad_w = torch.bmm(grad.transpose(1, 2), h).view(weight.shape) if ctx.needs_input_grad[1] else None
        grad_b = grad.sum(1, keepdim=True) if ctx.needs_input_grad[2] else None
        return grad_h, grad_w, grad_b


def freeze(module: nn.Module) -> nn.Module:
    """Mark a target network's parameters as constants."""
    for p in module.parameters():
        p.requires_grad_(False)
    return module


def member_views(tensor: torch.Tensor, members: int) -> list[torch.Tensor]:
    """Each member's block of a stacked tensor (leading axis members * rows), as views."""
    rows = tensor.shape[0] // members
    if rows == 1:
        return list(tensor.unbind(0))
    return list(tensor.unflatten(0, (members, rows)).unbind(0))


class MemberAdam:
    """torch.optim.Adam(fused=True) with its defaults, over stacked parameters, member by member.

    Adam is element-wise and the members' losses are summed (each member's gradient is
    that of its own loss), so this is M independent Adam optimizers; each kernel call gets
    one view per member, the tensors a member's own optimizer would see. `state[p]` holds
    `step`, `exp_avg` and `exp_avg_sq` of stacked parameter p (the step count shared: the
    members step together).
    """

    def __init__(self, params: Sequence[torch.nn.Parameter], lr: float, members: int,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = list(params)
        self.lr = float(lr)
        self.members = int(members)
        self.betas = betas
        self.eps = eps
        self.state: dict[torch.Tensor, dict[str, torch.Tensor]] = {}
        self._param_views = [member_views(p.detach(), self.members) for p in self.params]
        self._state_views: list[tuple[list[torch.Tensor], list[torch.Tensor]]] = []
        self._step: torch.Tensor | None = None

    def zero_grad(self, set_to_none: bool = True) -> None:
        for p in self.params:
            p.grad = None

    def _ensure_state(self) -> None:
        """Adam's state, zero, as torch creates it before the first step."""
        if self._step is not None:
            return
        self._step = torch.tensor(0.0, dtype=torch.float32, device=self.params[0].device)
        for p in self.params:
            state = {"step": self._step,
                     "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                     "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
            self.state[p] = state
            self._state_views.append((member_views(state["exp_avg"], self.members),
                                      member_views(state["exp_avg_sq"], self.members)))

    def step(self) -> None:
        if any(p.grad is None for p in self.params):
            raise RuntimeError("MemberAdam.step: every parameter needs a gradient (members step together)")
        with torch.no_grad():
            self._ensure_state()
            params, grads, exp_avgs, exp_avg_sqs = [], [], [], []
            for p, views, (avg, avg_sq) in zip(self.params, self._param_views, self._state_views,
                                               strict=True):
                params += views
                grads += member_views(p.grad, self.members)
                exp_avgs += avg
                exp_avg_sqs += avg_sq
            self._step.add_(1)
            torch._fused_adam_(params, grads, exp_avgs, exp_avg_sqs, [], [self._step] * len(params),
                               amsgrad=False, lr=self.lr, beta1=self.betas[0], beta2=self.betas[1],
                               weight_decay=0.0, eps=self.eps, maximize=False, grad_scale=None,
                               found_inf=None)

    def state_dict(self) -> dict[str, object]:
        """The step count and both moments of every parameter, in order (none before the first step)."""
        return {"step": None if self._step is None else self._step.detach().clone(),
                "exp_avg": [self.state[p]["exp_avg"].detach().clone() for p in self.state],
                "exp_avg_sq": [self.state[p]["exp_avg_sq"].detach().clone() for p in self.state]}

    def load_state_dict(self, state: dict[str, object]) -> None:
        if state["step"] is None:
            return
        with torch.no_grad():
            self._ensure_state()
            self._step.copy_(state["step"])
            for p, avg, avg_sq in zip(self.params, state["exp_avg"], state["exp_avg_sq"], strict=True):
                self.state[p]["exp_avg"].copy_(avg)
                self.state[p]["exp_avg_sq"].copy_(avg_sq)


class MemberPolyak:
    """targ <- polyak * targ + (1 - polyak) * online, one `_foreach_lerp_` over every member's block."""

    def __init__(self, targets: Sequence[torch.Tensor], onlines: Sequence[torch.Tensor],
                 members: int) -> None:
        self.targets = [v for t in targets for v in member_views(t.detach(), members)]
        self.onlines = [v for t in onlines for v in member_views(t.detach(), members)]

    def update(self, polyak: float) -> None:
        with torch.no_grad():
            torch._foreach_lerp_(self.targets, self.onlines, 1.0 - polyak)
