"""What TD3, SAC and BCQ share: M members (M >= 1), their streams, acting I/O, statistics, state.

A single run is an agent of one member; a cohort's students are the members of one
agent. Member m depends on its seed only:

- its initial weights come from `torch.Generator().manual_seed(seed)` (`nets.init_generators`);
- its torch noise (TD3's target smoothing, SAC's policy samples, BCQ's VAE and decoder
  latents) comes from `generators[m]`, another generator seeded with the seed;
- BCQ's acting latents come from a third one (`act_generators[m]`, `bcq.act_seed`);
- its exploration noise and minibatch indices come from the loop's numpy Generator
  `default_rng(seed)`, handed to `act` as `rngs[m]`.

`act` takes (M, obs_dim) observations and returns (M, act_dim) actions: one batched
forward and, on a GPU, one device-to-host copy. `update` takes a (M, B, ...) minibatch
and steps every member once; its statistics accumulate on the device (`MemberStats`).
`state_dict` is one checkpoint of all members (`AGENT_FORMAT`); `member_state_dict(m)`
is member m's as the state of an agent of one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch

from dcur_ros.buffers import Batch
from dcur_ros.config import AlgoConfig
from dcur_ros.errors import DcurError
from dcur_ros.transitions import EnvSpec

AGENT_FORMAT = "dcur-agent-members-1"
"""The layout of `state_dict()`: stacked networks and optimizers, then the members' streams."""

DEVICES = ("auto", "cpu", "cuda")
"""What `--device` accepts (also "cuda:N")."""


def resolve_device(device: str | torch.device) -> torch.device:
    """"auto" is cuda when a GPU is visible, else cpu; DcurError for cuda without one."""
    text = str(device or "cpu").strip().lower()
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    if text != "cpu" and not (text == "cuda" or text.startswith("cuda:")):
        raise DcurError(f"device must be auto, cpu or cuda (or cuda:N), got {device!r}")
    if text.startswith("cuda") and not torch.cuda.is_available():
        raise DcurError(f"device {device!r} asked for, but torch sees no CUDA GPU "
                        f"(torch {torch.__version__}); use --device cpu or auto")
    return torch.device(text)


def check_device(device: str) -> str:
    """`device` if it is a valid --device value (without needing the GPU to be there)."""
    text = str(device or "cpu").strip().lower()
    if text in DEVICES or (text.startswith("cuda:") and text[5:].isdigit()):
        return text
    raise DcurError(f"device must be auto, cpu or cuda (or cuda:N), got {device!r}")


def one_member(batch: Batch) -> Batch:
    """A (B, ...) minibatch as the (1, B, ...) minibatch of an agent of one member."""
    return Batch(obs=batch.obs[None], act=batch.act[None], rew=batch.rew.reshape(1, -1),
                 obs2=batch.obs2[None], done=batch.done.reshape(1, -1))


class UpdateStats:
    """One member's sums of an epoch's update diagnostics (loss_q, q1, q2, loss_pi), and their means."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def mean(self, key: str) -> float:
        count = self.counts.get(key, 0)
        return self.sums[key] / count if count else math.nan


class MemberStats:
    """The epoch means of loss_q, q1, q2 and loss_pi per member, accumulated on the device.

    Sums are float64 and start at 0.0, in update order; reading them (`take`) is the
    epoch's one host sync.
    """

    KEYS = ("loss_q", "q1", "q2", "loss_pi")

    def __init__(self, members: int, device: torch.device) -> None:
        self.sums = torch.zeros(members, len(self.KEYS), dtype=torch.float64, device=device)
        self.counts = [0] * len(self.KEYS)

    def add_q(self, loss_q: torch.Tensor, q: torch.Tensor) -> None:
        """loss_q (M,) and Q (M, 2, B) of one update."""
        self.sums[:, 0] += loss_q.detach()
        self.sums[:, 1:3] += q.detach().mean(dim=2)
        for i in range(3):
            self.counts[i] += 1

    def add_pi(self, loss_pi: torch.Tensor) -> None:
        self.sums[:, 3] += loss_pi.detach()
        self.counts[3] += 1

    def take(self) -> list[UpdateStats]:
        """One `UpdateStats` per member with the sums so far; then start afresh."""
        out = []
        for row in self.sums.tolist():
            stats = UpdateStats()
            for key, value, count in zip(self.KEYS, row, self.counts, strict=True):
                if count:
                    stats.sums[key], stats.counts[key] = value, count
            out.append(stats)
        self.sums.zero_()
        self.counts = [0] * len(self.KEYS)
        return out


class MemberAgent:
    """The members, device, streams, statistics and checkpoint state of TD3, SAC and BCQ.

    Subclasses build their networks and optimizers and name them in `CHECKPOINTED`.
    """

    algo = ""
    CHECKPOINTED: tuple[str, ...] = ()

    def __init__(self, spec: EnvSpec, config: AlgoConfig, seeds: Sequence[int], device: torch.device) -> None:
        if not seeds:
            raise DcurError("an agent needs at least one member (seed)")
        self.spec = spec
        self.config = config
        self.seeds = tuple(int(seed) for seed in seeds)
        self.members = len(self.seeds)
        self.device = torch.device(device)
        self.cpu = self.device.type == "cpu"
        self.act_limit = spec.act_limit
        self.low = np.asarray(spec.action_low, dtype=np.float64)
        self.high = np.asarray(spec.action_high, dtype=np.float64)
        self.generators = [torch.Generator(device=self.device).manual_seed(seed) for seed in self.seeds]
        self.stats = MemberStats(self.members, self.device)
        self._obs_staging: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    def randn(self, shape: Sequence[int], members: Sequence[int] | None = None,
              generators: Sequence[torch.Generator] | None = None) -> torch.Tensor:
        """(M, *shape) standard normals; row m from member m's generator (zeros for the others).

        `generators` defaults to the members' update streams (`self.generators`).
        """
        generators = self.generators if generators is None else generators
        if members is None and self.members == 1:
            return torch.randn((1, *shape), generator=generators[0], device=self.device)
        out = (torch.empty if members is None else torch.zeros)((self.members, *shape), device=self.device)
        for m in range(self.members) if members is None else members:
            torch.randn(tuple(shape), generator=generators[m], device=self.device, out=out[m])
        return out

    def observations(self, obs: np.ndarray) -> torch.Tensor:
        """(M, obs_dim) float64 observations as the float32 (M, 1, obs_dim) tensor on the device."""
        array = np.asarray(obs, dtype=np.float32)
        if self.cpu:
            return torch.from_numpy(array)[:, None, :]
        if self._obs_staging is None or self._obs_staging.shape != array.shape:
            self._obs_staging = torch.empty(array.shape, dtype=torch.float32).pin_memory()
        # Safe to reuse: the previous act ended with a device-to-host copy, so its upload is done.
        self._obs_staging.numpy()[...] = array
        return self._obs_staging.to(self.device, non_blocking=True)[:, None, :]

    def actions(self, actions: torch.Tensor) -> np.ndarray:
        """(M, act_dim) on the device as float64 numpy within the bounds: a GPU step's one host sync."""
        return np.clip(actions.cpu().numpy().astype(np.float64), self.low, self.high)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        """Each member's action (M, act_dim) for its row of `obs` (M, obs_dim).

        `active` (None: all) are the members that act; the others' rows are meaningless
        and they draw nothing from their streams. With `deterministic` false TD3 adds
        N(0, act_noise) noise drawn from `rngs[m]` and SAC samples its policy from
        `generators[m]`; BCQ decodes fresh latents from `act_generators[m]` at every call.
        """
        raise NotImplementedError

    def update(self, batch: Batch, step: int) -> None:
        """One gradient step of every member on its rows of `batch` ((M, B, ...) tensors)."""
        raise NotImplementedError

    def policy(self, latent_seed: int = 0) -> torch.nn.Module:
        """The deterministic policy of an agent of one member, for export (`dcur_ros.deploy.policy`).

        A module from float32 observations [batch, obs_dim] to float32 actions [batch, act_dim];
        `latent_seed` seeds whatever the policy fixes once (BCQ's latents).
        """
        raise DcurError(f"cannot export a {self.algo} policy: its agent defines no deterministic policy")

    def describe_policy(self, latent_seed: int = 0) -> dict[str, Any]:
        """An export's metadata about `policy(latent_seed)`: "dcur.computes", and what it fixed."""
        return {"dcur.computes": f"the {self.algo} policy"}

    def fit_critics(self, critic: torch.nn.Module, optimizer: torch.optim.Optimizer, obs: torch.Tensor,
                    act: torch.Tensor, backup: torch.Tensor) -> None:
        """Step the twin critics once toward the Bellman backup y (M, B), every member at once.

        Member m's loss is the sum over its two critics of the mean squared Bellman error,

            L_m = sum_{i=1,2} mean_b (Q_i(s_b, a_b) - y_b)^2,

        SpinningUp's `loss_q = loss_q1 + loss_q2`. The members' losses are summed for one
        backward pass: their parameters are disjoint, so each member gets its own gradient.
        """
        q = critic(obs, act)  # (M, 2, B): each member's Q1 and Q2
        loss_q = (q - backup[:, None, :]).square().mean(dim=2).sum(dim=1)
        optimizer.zero_grad(set_to_none=True)
        loss_q.sum().backward()
        optimizer.step()
        self.stats.add_q(loss_q, q)

    def step_actors(self, optimizer: torch.optim.Optimizer, loss_pi: torch.Tensor) -> None:
        """Step every member's actor once on its loss (M,); the gradient goes to the actors only.

        `inputs=self.actor_params` keeps the critics' parameters, which the loss also goes
        through, free of gradients that their next step would otherwise have to clear.
        """
        optimizer.zero_grad(set_to_none=True)
        loss_pi.sum().backward(inputs=self.actor_params)
        optimizer.step()
        self.stats.add_pi(loss_pi)

    def _streams(self) -> dict[str, list[torch.Generator]]:
        """The members' torch generators, by role."""
        return {"generators": self.generators}

    def _extra_state(self) -> dict[str, Any]:
        return {}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        pass

    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: networks, targets, optimizers, streams (on CPU)."""
        return {"format": AGENT_FORMAT, "algo": self.algo, "seeds": list(self.seeds),
                "parts": {name: _map_tensors(getattr(self, name).state_dict(), lambda t: t.detach().cpu())
                          for name in self.CHECKPOINTED},
                "streams": {role: [g.get_state() for g in generators]
                            for role, generators in self._streams().items()},
                "extra": self._extra_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        check_agent_state(state, self.algo, self.members)
        for name in self.CHECKPOINTED:
            part = _map_tensors(state["parts"][name], lambda t: t.to(self.device))
            getattr(self, name).load_state_dict(part)
        for role, generators in self._streams().items():
            for generator, saved in zip(generators, state["streams"][role], strict=True):
                generator.set_state(saved)
        self._load_extra_state(state["extra"])

    def member_state_dict(self, m: int) -> dict[str, Any]:
        """Member m's part of `state_dict()`: the state of an agent of one member with its seed."""
        state = self.state_dict()
        return {"format": AGENT_FORMAT, "algo": self.algo, "seeds": [self.seeds[m]],
                "parts": _member_part(state["parts"], m, self.members),
                "streams": {role: [saved[m]] for role, saved in state["streams"].items()},
                "extra": _member_part(state["extra"], m, self.members)}


def check_agent_state(state: Any, algo: str, members: int) -> None:
    """DcurError, in one line, unless `state` is an `AGENT_FORMAT` state of `members` `algo` members."""
    if not isinstance(state, dict) or state.get("format") != AGENT_FORMAT:
        raise DcurError("this checkpoint or policy was written by dcur-ros before TD3, SAC and BCQ had "
                        "one implementation over a member axis; it cannot be loaded, train the run again")
    if state.get("algo") != algo or len(state.get("seeds", ())) != members:
        raise DcurError(f"an agent of {members} {algo} member(s) cannot load the state of "
                        f"{len(state.get('seeds', ()))} {state.get('algo')} member(s)")


def _map_tensors(value: Any, fn: Callable[[torch.Tensor], torch.Tensor]) -> Any:
    """`value` (tensors in dicts and lists) with `fn` applied to every tensor."""
    if isinstance(value, torch.Tensor):
        return fn(value)
    if isinstance(value, dict):
        return {key: _map_tensors(item, fn) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_map_tensors(item, fn) for item in value)
    return value


def _member_part(value: Any, m: int, members: int) -> Any:
    """Member m's block of every stacked tensor (leading axis members * rows) and per-member list."""
    if isinstance(value, torch.Tensor):
        if value.dim() == 0:
            return value.clone()  # a shared step count
        rows = value.shape[0] // members
        return value[m * rows:(m + 1) * rows].clone()
    if isinstance(value, dict):
        return {key: _member_part(item, m, members) for key, item in value.items()}
    if isinstance(value, list) and len(value) == members and all(
            not isinstance(item, torch.Tensor) or item.dim() == 0 for item in value):
        return [value[m]]
    if isinstance(value, list | tuple):
        return type(value)(_member_part(item, m, members) for item in value)
    return value
