"""TD3, SAC and BCQ for a cohort: M members' networks batched along a leading member axis.

`make_cohort_agent(algo, spec, config, seeds, device)` builds the members' single agents
(`dcur_ros.algos.make_agent`, so each starts from exactly its single run's weights),
stacks their networks (`dcur_ros.cohort.nets`) and trains them with one optimizer per
role over the stacked parameters. Each update sums the members' losses and takes one
optimizer step: member m's gradient is the gradient of its own loss (the sum's partial
derivatives are 1), and Adam is element-wise, so this is M independent Adam optimizers
(all members step at the same clock t, so their step counts agree). The math of each
update is the single agent's, line by line (`dcur_ros.algos.td3|sac|bcq`).

Random streams are per member: member m draws its torch noise (TD3's target smoothing,
SAC's policy samples, BCQ's VAE and decoder latents) from its own `torch.Generator`
seeded with its seed, in the order its single run draws from the global generator after
`seed_run`; BCQ's acting latents come from a second generator per member, seeded as the
single agent's `act_generator`; exploration noise and minibatch indices come from
its own numpy Generator (`dcur_ros.cohort.loop`). So no member's randomness depends on
which other members share its cohort.

Acting takes one (M, obs_dim) array and returns (M, act_dim): one batched forward and,
on a GPU, one device-to-host copy (the only host sync of an environment step).
Members marked inactive (done with their test episodes) draw no random numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from dcur_ros.algos import make_agent
from dcur_ros.cohort.nets import (
    Binding,
    StackedDeterministicActor,
    StackedGaussianActor,
    StackedPerturbation,
    StackedTwinQ,
    StackedVAE,
    freeze,
)
from dcur_ros.cohort.optim import MemberAdam, MemberPolyak
from dcur_ros.config import AlgoConfig
from dcur_ros.errors import DcurError
from dcur_ros.evaluation import UpdateStats
from dcur_ros.transitions import EnvSpec

DEVICES = ("auto", "cpu", "cuda")
"""What `--device` accepts (also "cuda:N")."""


def resolve_device(device: str) -> torch.device:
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


class CohortStats:
    """The epoch means of loss_q, q1, q2 and loss_pi per member, accumulated on the device.

    Sums are float64 and start at 0.0, in update order, exactly as `UpdateStats` sums the
    Python floats of a single run; reading them (`take`) is the epoch's one host sync.
    """

    KEYS = ("loss_q", "q1", "q2", "loss_pi")

    def __init__(self, members: int, device: torch.device) -> None:
        self.sums = torch.zeros(members, len(self.KEYS), dtype=torch.float64, device=device)
        self.counts = [0] * len(self.KEYS)

    def add_q(self, values: torch.Tensor) -> None:
        """(M, 3) float32: loss_q, mean Q1, mean Q2 of one update."""
        self.sums[:, :3] += values.to(torch.float64)
        for i in range(3):
            self.counts[i] += 1

    def add_pi(self, loss_pi: torch.Tensor) -> None:
        self.sums[:, 3] += loss_pi.to(torch.float64)
        self.counts[3] += 1

    def take(self) -> list[UpdateStats]:
        """One `UpdateStats` per member with this epoch's sums; then start afresh."""
        rows = self.sums.tolist()
        out = []
        for row in rows:
            stats = UpdateStats()
            for key, value, count in zip(self.KEYS, row, self.counts, strict=True):
                if count:
                    stats.sums[key], stats.counts[key] = value, count
            out.append(stats)
        self.sums.zero_()
        self.counts = [0] * len(self.KEYS)
        return out


class CohortAgent:
    """What the TD3, SAC and BCQ cohort agents share: members, device, streams, stats, export."""

    algo = ""

    def __init__(self, agents: Sequence[Any], seeds: Sequence[int], device: torch.device) -> None:
        if not agents:
            raise DcurError("a cohort needs at least one member")
        self.agents = list(agents)
        self.members = len(self.agents)
        self.spec: EnvSpec = agents[0].spec
        self.config: AlgoConfig = agents[0].config
        self.device = torch.device(device)
        self.cpu = self.device.type == "cpu"
        self.act_limit = self.spec.act_limit
        self.low = np.asarray(self.spec.action_low, dtype=np.float64)
        self.high = np.asarray(self.spec.action_high, dtype=np.float64)
        self.seeds = tuple(int(seed) for seed in seeds)
        self.generators = [torch.Generator(device=self.device).manual_seed(seed) for seed in self.seeds]
        self.stats = CohortStats(self.members, self.device)
        self._exports: list[tuple[Binding, list[torch.optim.Optimizer], MemberAdam | None]] = []
        self._obs_staging: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.config.batch_size

    # ------------------------------------------------------------------ randomness

    def randn(self, shape: Sequence[int], members: Sequence[int] | None = None,
              generators: Sequence[torch.Generator] | None = None) -> torch.Tensor:
        """(M, *shape) standard normals; row m from member m's generator (zeros for the others).

        `generators` defaults to the members' update streams (`self.generators`).
        """
        generators = self.generators if generators is None else generators
        out = (torch.empty if members is None else torch.zeros)((self.members, *shape), device=self.device)
        for m in range(self.members) if members is None else members:
            torch.randn(tuple(shape), generator=generators[m], device=self.device, out=out[m])
        return out

    # ------------------------------------------------------------------ acting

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

    def _actions(self, actions: torch.Tensor) -> np.ndarray:
        """(M, act_dim) on the device as float64 numpy: the step's one host sync on a GPU."""
        return actions.cpu().numpy().astype(np.float64)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        """Each member's action for its observation, as its single agent's `act` gives it.

        `active` (None: all) are the members that act; the others' rows are meaningless
        and they draw nothing from their streams.
        """
        raise NotImplementedError

    def update(self, batch: Any, step: int) -> None:
        """One gradient step of every member on its rows of `batch` ((M, B, ...) tensors)."""
        raise NotImplementedError

    # ------------------------------------------------------------------ export

    def _export(self, bindings: list[Binding], optimizers: list[torch.optim.Optimizer] | None = None,
                stacked: MemberAdam | None = None) -> None:
        for binding in bindings:
            self._exports.append((binding, optimizers or [], stacked))

    def member_agent(self, m: int) -> Any:
        """Member m's single agent holding its current weights and optimizer states (on CPU)."""
        with torch.no_grad():
            for binding, optimizers, stacked in self._exports:
                member = binding.members[m]
                member.copy_(binding.take(binding.stacked.detach(), m).to(member.device))
                if stacked is None:
                    continue
                state = stacked.state.get(binding.stacked)
                if not state:
                    continue
                optimizers[m].state[member] = {
                    key: (value.detach().clone().cpu() if key == "step"
                          else binding.take(value, m).detach().clone().cpu())
                    for key, value in state.items()
                }
        self._export_extra(m)
        return self.agents[m]

    def _export_extra(self, m: int) -> None:
        pass

    def reclaim(self, m: int) -> None:
        """Take back the random streams member m's single agent (`member_agent(m)`) has moved on."""

    # ------------------------------------------------------------------ checkpoints

    def _streams(self) -> dict[str, list[torch.Generator]]:
        """The members' torch generators, by role (what a checkpoint saves besides the weights)."""
        return {"generators": self.generators}

    def state_dict(self) -> dict[str, Any]:
        """Everything the cohort agent needs to continue exactly, on CPU, in single-agent form.

        "members": member m's single agent's state dict (`member_agent(m).state_dict()`:
        networks, targets, optimizer states; the layout of a single run's checkpoint);
        "streams": the states of the members' torch generators (`_streams`), which draw
        the agents' noise and do not live in the single agents. The tensors are the
        single agents' own: save them at once.
        """
        return {"members": [self.member_agent(m).state_dict() for m in range(self.members)],
                "streams": {role: [g.get_state() for g in generators]
                            for role, generators in self._streams().items()}}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Continue from a `state_dict()`: each member's single agent loads its part, which is then
        copied into the stacked networks and optimizers (the inverse of `member_agent`)."""
        members = state.get("members") if isinstance(state, dict) else None
        if not isinstance(members, list) or len(members) != self.members:
            raise DcurError(f"a cohort agent of {self.members} members cannot load the state of "
                            f"{'?' if not isinstance(members, list) else len(members)}")
        for m, member_state in enumerate(members):
            self.agents[m].load_state_dict(member_state)
            self._import_member(m)
        for role, generators in self._streams().items():
            for generator, saved in zip(generators, state["streams"][role], strict=True):
                generator.set_state(saved)

    def _import_member(self, m: int) -> None:
        with torch.no_grad():
            for binding, optimizers, stacked in self._exports:
                member = binding.members[m]
                binding.take(binding.stacked.detach(), m).copy_(member.detach().to(self.device))
                state = None if stacked is None else optimizers[m].state.get(member)
                if state:
                    stacked.load_member_state(binding.stacked, m,
                                              {k: v.to(self.device) for k, v in state.items()}, binding.take)
        self._import_extra(m)

    def _import_extra(self, m: int) -> None:
        pass


def _on(module: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    return module.to(device)


class CohortTD3(CohortAgent):
    algo = "td3"

    def __init__(self, agents: Sequence[Any], seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(agents, seeds, device)
        self.actor = _on(StackedDeterministicActor([a.actor for a in agents]), self.device)
        self.critic = _on(StackedTwinQ([a.critic for a in agents]), self.device)
        self.actor_targ = freeze(_on(StackedDeterministicActor([a.actor_targ for a in agents]), self.device))
        self.critic_targ = freeze(_on(StackedTwinQ([a.critic_targ for a in agents]), self.device))
        self.actor_params = list(self.actor.parameters())
        self.online_params = self.actor_params + list(self.critic.parameters())
        self.target_params = list(self.actor_targ.parameters()) + list(self.critic_targ.parameters())
        self.polyak = MemberPolyak(self.target_params, self.online_params, self.members)
        cfg = self.config
        self.pi_optimizer = MemberAdam(self.actor_params, cfg.pi_lr, self.members)
        self.q_optimizer = MemberAdam(list(self.critic.parameters()), cfg.q_lr, self.members)
        self._export(self.actor.bindings([a.actor for a in agents]), [a.pi_optimizer for a in agents],
                     self.pi_optimizer)
        self._export(self.critic.bindings([a.critic for a in agents]), [a.q_optimizer for a in agents],
                     self.q_optimizer)
        self._export(self.actor_targ.bindings([a.actor_targ for a in agents]))
        self._export(self.critic_targ.bindings([a.critic_targ for a in agents]))

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        with torch.no_grad():
            a = self._actions(self.actor(self.observations(obs), vector=True)[:, 0])
        if not deterministic:
            for m in range(self.members) if active is None else active:
                a[m] = a[m] + self.config.act_noise * rngs[m].standard_normal(a[m].shape)
        return np.clip(a, self.low, self.high)

    def update(self, batch: Any, step: int) -> None:
        cfg = self.config
        obs, act, obs2, rew, done = batch.obs, batch.act, batch.obs2, batch.rew, batch.done

        with torch.no_grad():
            pi_targ = self.actor_targ(obs2)
            epsilon = self.randn(pi_targ.shape[1:]) * cfg.target_noise
            epsilon = epsilon.clamp_(-cfg.noise_clip, cfg.noise_clip)
            a2 = (pi_targ + epsilon).clamp_(-self.act_limit, self.act_limit)
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=1)
            backup = rew + cfg.gamma * (1 - done) * q_pi_targ

        q = self.critic(obs, act)  # (M, 2, B)
        loss_q = (q - backup[:, None, :]).square().mean(dim=2).sum(dim=1)
        self.q_optimizer.zero_grad(set_to_none=True)
        loss_q.sum().backward()
        self.q_optimizer.step()
        self.stats.add_q(torch.cat([loss_q.detach()[:, None], q.detach().mean(dim=2)], dim=1))

        if step % cfg.policy_delay == 0:
            loss_pi = -self.critic.q1(obs, self.actor(obs)).mean(dim=1)
            self.pi_optimizer.zero_grad(set_to_none=True)
            loss_pi.sum().backward(inputs=self.actor_params)
            self.pi_optimizer.step()
            self.polyak.update(cfg.polyak)
            self.stats.add_pi(loss_pi.detach())


class CohortSAC(CohortAgent):
    algo = "sac"

    def __init__(self, agents: Sequence[Any], seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(agents, seeds, device)
        cfg = self.config
        self.actor = _on(StackedGaussianActor([a.actor for a in agents]), self.device)
        self.critic = _on(StackedTwinQ([a.critic for a in agents]), self.device)
        self.critic_targ = freeze(_on(StackedTwinQ([a.critic_targ for a in agents]), self.device))
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.target_params = list(self.critic_targ.parameters())
        self.polyak = MemberPolyak(self.target_params, self.critic_params, self.members)
        self.pi_optimizer = MemberAdam(self.actor_params, cfg.lr, self.members)
        self.q_optimizer = MemberAdam(self.critic_params, cfg.lr, self.members)
        self.target_entropy = agents[0].target_entropy
        self.alpha: float | torch.Tensor = cfg.alpha
        self.log_alphas: list[torch.Tensor] = []
        self.alpha_optimizer = None
        if cfg.learn_alpha:
            # One 0-dim parameter per member, as each single agent has: Adam's default (not
            # fused) then updates each exactly as the member's own optimizer would.
            self.log_alphas = [a.log_alpha.detach().clone().to(self.device).requires_grad_() for a in agents]
            self.alpha_optimizer = torch.optim.Adam(self.log_alphas, lr=cfg.lr)
            self.alpha = torch.full((self.members, 1), cfg.alpha, dtype=torch.float32, device=self.device)
        self._export(self.actor.bindings([a.actor for a in agents]), [a.pi_optimizer for a in agents],
                     self.pi_optimizer)
        self._export(self.critic.bindings([a.critic for a in agents]), [a.q_optimizer for a in agents],
                     self.q_optimizer)
        self._export(self.critic_targ.bindings([a.critic_targ for a in agents]))

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        with torch.no_grad():
            noise = None if deterministic else self.randn((1, self.spec.action_dim), active)
            a, _ = self.actor(self.observations(obs), noise, with_logprob=False, vector=True)
            actions = self._actions(a[:, 0])
        return np.clip(actions, self.low, self.high)

    def update(self, batch: Any, step: int) -> None:
        cfg = self.config
        obs, act, obs2, rew, done = batch.obs, batch.act, batch.obs2, batch.rew, batch.done
        alpha = self.alpha
        noise_shape = (obs.shape[1], self.spec.action_dim)

        with torch.no_grad():
            a2, logp_a2 = self.actor(obs2, self.randn(noise_shape))
            q_pi_targ = self.critic_targ(obs2, a2).amin(dim=1)
            backup = rew + cfg.gamma * (1 - done) * (q_pi_targ - alpha * logp_a2)

        q = self.critic(obs, act)
        loss_q = (q - backup[:, None, :]).square().mean(dim=2).sum(dim=1)
        self.q_optimizer.zero_grad(set_to_none=True)
        loss_q.sum().backward()
        self.q_optimizer.step()

        pi, logp_pi = self.actor(obs, self.randn(noise_shape))
        q_pi = self.critic(obs, pi).amin(dim=1)
        loss_pi = (alpha * logp_pi - q_pi).mean(dim=1)
        self.pi_optimizer.zero_grad(set_to_none=True)
        loss_pi.sum().backward(inputs=self.actor_params)
        self.pi_optimizer.step()

        if self.alpha_optimizer is not None:
            logp = logp_pi.detach()
            loss_alpha = torch.stack([-(log_alpha * (logp[m] + self.target_entropy)).mean()
                                      for m, log_alpha in enumerate(self.log_alphas)])
            self.alpha_optimizer.zero_grad(set_to_none=True)
            loss_alpha.sum().backward()
            self.alpha_optimizer.step()
            self.alpha = torch.stack([la.detach() for la in self.log_alphas]).exp()[:, None]

        self.polyak.update(cfg.polyak)
        self.stats.add_q(torch.cat([loss_q.detach()[:, None], q.detach().mean(dim=2)], dim=1))
        self.stats.add_pi(loss_pi.detach())

    def _export_extra(self, m: int) -> None:
        if self.alpha_optimizer is None:
            return
        agent = self.agents[m]
        with torch.no_grad():
            agent.log_alpha.copy_(self.log_alphas[m].detach().cpu())
        agent.alpha = float(self.alpha[m, 0])
        state = self.alpha_optimizer.state.get(self.log_alphas[m])
        if state:
            agent.alpha_optimizer.state[agent.log_alpha] = {k: v.detach().clone().cpu()
                                                            for k, v in state.items()}

    def _import_extra(self, m: int) -> None:
        if self.alpha_optimizer is None:
            return
        agent = self.agents[m]
        with torch.no_grad():
            self.log_alphas[m].copy_(agent.log_alpha.detach().to(self.device))
            self.alpha[m, 0] = float(agent.alpha)  # the float the export took from this very tensor
        state = agent.alpha_optimizer.state.get(agent.log_alpha)
        if state:
            # torch's Adam (not fused) keeps `step` on the CPU, whatever the parameter's device.
            self.alpha_optimizer.state[self.log_alphas[m]] = {
                k: v.detach().clone() if k == "step" else v.detach().clone().to(self.device)
                for k, v in state.items()}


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


class CohortBCQ(CohortAgent):
    algo = "bcq"

    def __init__(self, agents: Sequence[Any], seeds: Sequence[int], device: torch.device) -> None:
        super().__init__(agents, seeds, device)
        cfg = self.config
        self.latent_dim = agents[0].vae.latent_dim
        self.actor = _on(StackedPerturbation([a.actor for a in agents]), self.device)
        self.critic = _on(StackedTwinQ([a.critic for a in agents]), self.device)
        self.vae = _on(StackedVAE([a.vae for a in agents]), self.device)
        self.actor_targ = freeze(_on(StackedPerturbation([a.actor_targ for a in agents]), self.device))
        self.critic_targ = freeze(_on(StackedTwinQ([a.critic_targ for a in agents]), self.device))
        self.actor_params = list(self.actor.parameters())
        self.online_params = self.actor_params + list(self.critic.parameters())
        self.target_params = list(self.actor_targ.parameters()) + list(self.critic_targ.parameters())
        self.polyak = MemberPolyak(self.target_params, self.online_params, self.members)
        self.actor_optimizer = MemberAdam(self.actor_params, cfg.actor_lr, self.members)
        self.critic_optimizer = MemberAdam(list(self.critic.parameters()), cfg.critic_lr, self.members)
        self.vae_optimizer = MemberAdam(list(self.vae.parameters()), cfg.vae_lr, self.members)
        self._export(self.actor.bindings([a.actor for a in agents]), [a.actor_optimizer for a in agents],
                     self.actor_optimizer)
        self._export(self.critic.bindings([a.critic for a in agents]),
                     [a.critic_optimizer for a in agents], self.critic_optimizer)
        self._export(self.vae.bindings([a.vae for a in agents]), [a.vae_optimizer for a in agents],
                     self.vae_optimizer)
        self._export(self.actor_targ.bindings([a.actor_targ for a in agents]))
        self._export(self.critic_targ.bindings([a.critic_targ for a in agents]))
        # Acting draws its latents from each member's own act generator, as BCQAgent.act does.
        self.act_generators = [torch.Generator(device=self.device).manual_seed(a.act_generator.initial_seed())
                               for a in agents]

    def latents(self, rows: int, members: Sequence[int] | None = None,
                generators: Sequence[torch.Generator] | None = None) -> torch.Tensor:
        """Fujimoto's decoder latents: N(0, 1) clipped to [-0.5, 0.5], (M, rows, latent_dim)."""
        return self.randn((rows, self.latent_dim), members, generators).clamp(-0.5, 0.5)

    def act(self, obs: np.ndarray, deterministic: bool, rngs: Sequence[np.random.Generator],
            active: Sequence[int] | None = None) -> np.ndarray:
        # As Fujimoto's select_action: fresh latents at every call, acting or testing alike.
        n = self.config.n_act_samples
        with torch.no_grad():
            state = self.observations(obs).repeat(1, n, 1)  # (M, n, obs_dim)
            a = self.actor(state, self.vae.decode(state, self.latents(n, active, self.act_generators)))
            best = self.critic.q1(state, a).argmax(dim=1)
            action = a[torch.arange(self.members, device=self.device), best]
            actions = self._actions(action)
        return np.clip(actions, self.low, self.high)

    def update(self, batch: Any, step: int) -> None:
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

        q = self.critic(obs, act)
        loss_q = (q - backup[:, None, :]).square().mean(dim=2).sum(dim=1)
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss_q.sum().backward()
        self.critic_optimizer.step()

        with torch.no_grad():
            sampled = self.vae.decode(obs, self.latents(n))
        loss_pi = -self.critic.q1(obs, self.actor(obs, sampled)).mean(dim=1)
        self.actor_optimizer.zero_grad(set_to_none=True)
        loss_pi.sum().backward(inputs=self.actor_params)
        self.actor_optimizer.step()

        self.polyak.update(1.0 - cfg.tau)
        self.stats.add_q(torch.cat([loss_q.detach()[:, None], q.detach().mean(dim=2)], dim=1))
        self.stats.add_pi(loss_pi.detach())

    def _streams(self) -> dict[str, list[torch.Generator]]:
        return {"generators": self.generators, "act_generators": self.act_generators}

    def _export_extra(self, m: int) -> None:
        if self.cpu:
            self.agents[m].act_generator.set_state(self.act_generators[m].get_state())

    def reclaim(self, m: int) -> None:
        if self.cpu:
            self.act_generators[m].set_state(self.agents[m].act_generator.get_state())


COHORT_AGENTS: dict[str, type[CohortAgent]] = {"td3": CohortTD3, "sac": CohortSAC, "bcq": CohortBCQ}


def make_cohort_agent(algo: str, spec: EnvSpec, config: AlgoConfig | None, seeds: Sequence[int],
                      device: str | torch.device = "cpu") -> CohortAgent:
    """One cohort agent for members with these `seeds` (member m starts as make_agent(..., seeds[m]))."""
    algo = algo.lower()
    if algo not in COHORT_AGENTS:
        raise DcurError(f"unknown algorithm {algo!r}; choose one of {list(COHORT_AGENTS)}")
    if not seeds:
        raise DcurError("a cohort needs at least one member")
    resolved = device if isinstance(device, torch.device) else resolve_device(device)
    agents = [make_agent(algo, spec, config, int(seed)) for seed in seeds]
    return COHORT_AGENTS[algo](agents, [int(seed) for seed in seeds], resolved)
