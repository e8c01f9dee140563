"""Adam and the Polyak average of a cohort, stepping each member's block as its own tensor.

Adam is element-wise, so one optimizer over the stacked parameters is M independent
optimizers in exact arithmetic. torch's CPU kernels for fused Adam and for `lerp` are
vectorised with a scalar tail, and the two round differently, so a member whose block
lands on another part of the loop would drift by an ulp now and then. `MemberAdam` and
`member_lerp_` therefore hand the kernels one view per member (the member's block, the
shape its single agent's tensor has), exactly the tensors the single agents' fused
`torch.optim.Adam` and `_foreach_lerp_` see. The per-member views cost only C++ loop
iterations (one kernel call over all lists), not Python-level operations per member.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch


def member_views(tensor: torch.Tensor, members: int) -> list[torch.Tensor]:
    """Each member's block of a stacked tensor (leading axis members * rows), as views."""
    rows = tensor.shape[0] // members
    if rows == 1:
        return list(tensor.unbind(0))
    return list(tensor.unflatten(0, (members, rows)).unbind(0))


class MemberAdam:
    """torch.optim.Adam(fused=True) with its defaults, over stacked parameters, member by member.

    `state[p]` holds `step`, `exp_avg` and `exp_avg_sq` of stacked parameter p, as
    torch's Adam keeps them (so a member's slice is its single optimizer's state).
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
        """Adam's state, zero, as torch creates it before the first step (the step count shared)."""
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

    def load_member_state(self, param: torch.Tensor, m: int, state: Mapping[str, torch.Tensor],
                          take: Callable[[torch.Tensor, int], torch.Tensor]) -> None:
        """Member m's single optimizer state of stacked parameter `param` (`take`: its block), copied in.

        The inverse of what `CohortAgent.member_agent` exports. The step count is one tensor for
        all members: they step together, so their counts are equal.
        """
        with torch.no_grad():
            self._ensure_state()
            self._step.copy_(state["step"])
            own = self.state[param]
            for key in ("exp_avg", "exp_avg_sq"):
                take(own[key], m).copy_(state[key])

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


class MemberPolyak:
    """targ <- polyak * targ + (1 - polyak) * online, as `polyak_update`, member block by block."""

    def __init__(self, targets: Sequence[torch.Tensor], onlines: Sequence[torch.Tensor],
                 members: int) -> None:
        self.targets = [v for t in targets for v in member_views(t.detach(), members)]
        self.onlines = [v for t in onlines for v in member_views(t.detach(), members)]

    def update(self, polyak: float) -> None:
        with torch.no_grad():
            torch._foreach_lerp_(self.targets, self.onlines, 1.0 - polyak)
