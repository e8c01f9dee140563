"""The Ray sweep engine: the same experiment, the same run directories, on a Ray cluster.

`dcur sweep EXPERIMENT.toml --engine ray [--address ADDRESS]` hands each run, or each
cohort of students, to Ray as a task that declares its resources (one CPU; a cohort on
cuda one GPU too). Cohorts are cut so that the cluster's CPUs all have one. Everything
else is the local engine's (`dcur_ros.launch.sweep.Engine`): teachers before students,
status files, skipping done runs and redoing the rest, refusing a run directory made
with other settings, Ctrl-C. The output directory must be on storage that every node of the cluster sees.

A task runs the run's worker process (`python -m dcur_ros.launch.worker`) in a
session of its own and waits for it:

- a Ray worker that dies (killed, its node lost) makes Ray retry the task, up to
  `max_retries` times; each attempt first kills what is left of the last one, then
  continues the run (or cohort) from its checkpoint or starts it again from a clean
  directory (`start_worker`), so every run finishes exactly once;
- Ray does not reap grandchildren, so the run's worker and its ROS nodes get SIGTERM
  from the kernel when their parent dies (PR_SET_PDEATHSIG, see
  `dcur_ros.launch.environment.die_with_parent`), and a cancelled task stops its
  worker's process group, whose supervisor stops its nodes;
- each run over ROS keeps its own namespace, so runs on one host never meet.

`ray.init` is called here only when no Ray is running in this process; without an
address it starts a local instance on the loopback interface with the dashboard off, whose
workers run at the sweep's own niceness (Ray's default is 15). A cluster given by address
keeps the niceness it was started with (`RAY_worker_niceness`).
"""

from __future__ import annotations

import contextlib
import os
import sys
from pathlib import Path
from typing import Any

from dcur_ros.errors import DcurError, one_line
from dcur_ros.experiment import Experiment
from dcur_ros.launch.sweep import Engine
from dcur_ros.launch.sweep_plan import Unit
from dcur_ros.launch.worker_processes import start_worker, stop_worker
from dcur_ros.run import LearnCohort

DEFAULT_MAX_RETRIES = 3


def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise DcurError("the Ray engine needs Ray: pip install 'dcur-ros[ray]' (or ray)") from None
    return ray


def run_task(run_file: str, log: str, run_dir: str, member_dirs: tuple[str, ...] = ()) -> int:
    """The body of one Ray task: one attempt at a run or cohort, in a worker process; its exit code."""
    process = start_worker(Path(run_file), Path(log), Path(run_dir), [Path(d) for d in member_dirs])
    try:
        return process.wait()
    except BaseException:
        stop_worker(process)  # cancelled (KeyboardInterrupt in the task) or the task is torn down
        raise


class RayEngine(Engine):
    """Runs an experiment's runs as Ray tasks."""

    name = "ray"

    def __init__(self, experiment: Experiment, address: str | None = None,
                 max_retries: int = DEFAULT_MAX_RETRIES, cpus_per_run: float = 1.0,
                 num_cpus: int | None = None, **options: Any) -> None:
        ray = _import_ray()
        self._started_ray = False
        if not ray.is_initialized():
            env = {"RAY_USAGE_STATS_ENABLED": "0"}
            os.environ.update({k: v for k, v in env.items() if k not in os.environ})
            init: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                    "runtime_env": {"env_vars": {"PYTHONPATH": _source_root()}}}
            if address:
                init["address"] = address
            else:
                # Ray runs its workers at niceness 15, under the driver: the runs are the work here,
                # and at 15 anything else on the machine starved them (9 times slower beside 3 busy
                # processes on 2 cores). They run at the sweep's own niceness, as the local engine's.
                init.update(num_cpus=num_cpus or os.cpu_count() or 1, _node_ip_address="127.0.0.1",
                            _system_config={"worker_niceness": os.nice(0)})
            try:
                ray.init(**init)
            except Exception as exc:  # ray raises ConnectionError, RuntimeError, ValueError, ...
                where = address or "local"
                raise DcurError(f"cannot start or reach Ray ({where}): {one_line(exc)}") from None
            self._started_ray = True
        self._ray = ray
        self._cpus_per_run = cpus_per_run
        self._task = ray.remote(num_cpus=cpus_per_run, max_retries=max_retries)(run_task)
        # Ray queues tasks by their resources; the engine need not hold any back.
        super().__init__(experiment, jobs=1 << 30, **options)

    @property
    def slots(self) -> int:
        """Runs the cluster can hold at once: its CPUs over the CPUs a run declares."""
        cpus = float(self._ray.cluster_resources().get("CPU", 1))
        return max(1, int(cpus // self._cpus_per_run))

    def launch(self, unit: Unit, run_file: Path, log: Path) -> Any:
        task = self._task
        if isinstance(unit.run, LearnCohort) and unit.run.device == "cuda":
            task = task.options(num_gpus=1)
        return task.remote(str(run_file.resolve()), str(log.resolve()), str(unit.out.resolve()),
                           tuple(str(d.resolve()) for d in unit.member_dirs))

    def poll(self, handle: Any) -> int | None:
        ready, _ = self._ray.wait([handle], timeout=0)
        if not ready:
            return None
        try:
            return int(self._ray.get(handle))
        except Exception as exc:  # the task failed past its retries, or was cancelled
            print(f"dcur sweep: ray task failed: {one_line(exc)}",
                  file=sys.stderr)
            return -1

    def terminate(self, handle: Any) -> None:
        ray = self._ray
        ray.cancel(handle, force=False)
        ready, _ = ray.wait([handle], timeout=30)
        if not ready:
            ray.cancel(handle, force=True)  # the task's worker dies; PDEATHSIG stops the run
        with contextlib.suppress(Exception):  # a cancelled task raises on get, as it should
            ray.get(handle, timeout=30)

    def close(self) -> None:
        if self._started_ray:
            self._ray.shutdown()
            self._started_ray = False


def _source_root() -> str:
    """Where dcur_ros lives, so Ray workers import the same code as the driver."""
    return str(Path(__file__).resolve().parents[2])
