"""How long a sweep's plan takes on this machine: measured rates, else a short timed probe.

A unit's seconds per gradient step (`Rate`) come, in this order of preference, from

* its own progress: a run or cohort that has written progress.csv rows (running, or
  interrupted and resuming) took the seconds per gradient step of its median epoch,
  everything included (acting, test episodes, checkpoints) but pauses and bursts of other
  load, which the median leaves out;
* a unit of the same shape already measured in the same plan (the same kind, algorithm,
  environment and number of members);
* a probe: a few updates of the unit's own algorithm, networks and cohort size on random
  minibatches, plus environment steps with the policy acting, timed here on one thread.
  A probed teacher is charged its environment steps and every unit its test episodes at
  their full length (`max_ep_len`), so a probed estimate leans long.

The units then run on `slots` workers as the sweep schedules them: in plan order, each
as soon as a worker is free and the runs it waits for are done. The makespan of that
schedule is the estimate.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

from dcur_ros.errors import DcurError
from dcur_ros.results.runlog import epoch_increments, read_progress

PROBE_UPDATES = 30
PROBE_ENV_STEPS = 200


@dataclass(frozen=True)
class Rate:
    """Seconds per gradient step of one unit, and where the figure came from."""

    seconds_per_step: float
    source: str
    """"measured" (the unit's own progress or a unit of its shape) or "probe"."""


@dataclass(frozen=True)
class Shape:
    """What decides a unit's speed."""

    kind: str
    algo: str
    env_id: str
    members: int


@dataclass(frozen=True)
class Job:
    """One unit of the schedule, as the estimate sees it."""

    name: str
    shape: Shape
    gradient_steps: int
    """Still to do."""
    env_steps: int
    test_steps: int
    """Environment steps of its test episodes at full length, all members together."""
    after: tuple[str, ...]
    progress: Path | None
    """A progress.csv whose rows say how fast this unit has run so far."""
    algo_config: Any = None
    """The unit's algorithm settings (None: the algorithm's defaults), for the probe."""
    beside: tuple[str, ...] = ()
    """Jobs it starts with and cannot end before (a live student's teacher)."""


@dataclass(frozen=True)
class Estimate:
    seconds: float
    rates: dict[str, Rate]
    """By job name."""

    def summary(self, slots: int) -> str:
        sources = sorted({rate.source for rate in self.rates.values()})
        return (f"estimated wall time on this machine with {slots} worker(s): "
                f"about {format_duration(self.seconds)} (rates: {' and '.join(sources) or 'none needed'})")


def format_duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def measured_rate(progress: Path | None) -> float | None:
    """Seconds per gradient step of a progress.csv's median epoch, None without a usable row.

    The median, not the total's average: an epoch during which the run was paused (SIGSTOP)
    or shared the cores with other work would make the rest of a long run look that slow.
    """
    if progress is None or not progress.is_file():
        return None
    try:
        rows = read_progress(progress)
    except DcurError:
        return None
    rates = [seconds / steps for seconds, steps in epoch_increments(rows) if seconds > 0 and steps > 0]
    return statistics.median(rates) if rates else None


def estimate(jobs: Sequence[Job], slots: int, probe: Callable[[Job], float] | None = None) -> Estimate:
    """The makespan of `jobs` on `slots` workers, with each job's rate (see the module docstring)."""
    probe = probe or probe_seconds_per_step
    by_shape: dict[Shape, Rate] = {}
    rates: dict[str, Rate] = {}
    for job in jobs:
        seconds = measured_rate(job.progress)
        if seconds is not None:
            rates[job.name] = by_shape[job.shape] = Rate(seconds, "measured")
    for job in jobs:
        if job.name not in rates:
            if job.shape not in by_shape:
                by_shape[job.shape] = Rate(probe(job), "probe")
            rates[job.name] = by_shape[job.shape]
    return Estimate(schedule(jobs, {name: rate.seconds_per_step for name, rate in rates.items()},
                             slots), rates)


def schedule(jobs: Sequence[Job], seconds_per_step: dict[str, float], slots: int) -> float:
    """When the last job ends if each starts, in order, on the first free worker after its prerequisites.

    A job started beside another (a live student beside its teacher) starts once that one has, and
    ends no earlier than it.
    """
    free = [0.0] * max(1, slots)
    starts: dict[str, float] = {}
    ends: dict[str, float] = {}
    for job in jobs:
        worker = min(range(len(free)), key=free.__getitem__)
        start = max([free[worker], *(ends.get(name, 0.0) for name in job.after),
                     *(starts.get(name, 0.0) for name in job.beside)])
        end = max([start + job.gradient_steps * seconds_per_step[job.name],
                   *(ends.get(name, 0.0) for name in job.beside)])
        starts[job.name], ends[job.name] = start, end
        free[worker] = end
    return max(ends.values(), default=0.0)


def probe_seconds_per_step(job: Job) -> float:
    """Time a few of the job's own updates, and its acting, on one thread (see the module docstring)."""
    import numpy as np
    import torch  # only for a probe: a plan with measured rates needs neither torch nor gymnasium

    from dcur_ros.algos import make_agent
    from dcur_ros.sim import env_spec_of, make_env

    members = job.shape.members
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    env = make_env(job.shape.env_id)
    try:
        spec = env_spec_of(env, job.shape.env_id)
        agent = make_agent(job.shape.algo, spec, job.algo_config, list(range(members)))
        rows = agent.batch_size
        obs_shape, act_shape = (members, rows, spec.observation_dim), (members, rows, spec.action_dim)
        batch = SimpleNamespace(obs=torch.randn(obs_shape), act=torch.rand(act_shape),
                                obs2=torch.randn(obs_shape), rew=torch.randn(members, rows),
                                done=torch.zeros(members, rows))
        update_s = _seconds_each(lambda step: agent.update(batch, step), PROBE_UPDATES)

        rngs = [np.random.default_rng(m) for m in range(members)]
        obs, _ = env.reset(seed=0)
        observations = np.repeat(obs[None], members, axis=0)
        act_s = _seconds_each(lambda _: agent.act(observations, False, rngs), PROBE_ENV_STEPS)
        action = env.action_space.sample()

        def env_step(_: int) -> None:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

        env_s = _seconds_each(env_step, PROBE_ENV_STEPS)
    finally:
        env.close()
        torch.set_num_threads(threads)
    acting = job.env_steps * (env_s + act_s) + job.test_steps * (env_s + act_s / members)
    return update_s + acting / max(1, job.gradient_steps)


def _seconds_each(call: Callable[[int], object], times: int) -> float:
    for step in range(3):
        call(step)
    start = time.perf_counter()
    for step in range(times):
        call(step)
    return (time.perf_counter() - start) / times
