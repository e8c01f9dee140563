"""A small process supervisor for running several nodes together.

launch_ros is not on PyPI, so dcur-ros starts its nodes itself. Each node is its own
process. `Supervisor.run()` waits for the *main* nodes (say, the teacher) to finish;
the *service* nodes (simulator, logger) are then stopped with SIGINT so they close
cleanly. If any node dies first, every other node is stopped and `NodeDied` names it.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dcur_ros.errors import DcurError, NodeDied
from dcur_ros.launch.environment import prepare_child_session, ros_environment

STOP_GRACE_S = 10.0
"""Seconds a node has after SIGINT to close cleanly (a logger flushes and closes its bag) before SIGKILL.
The one grace time of the launchers: a sweep gives a worker twice it, its supervisor first using it."""


@dataclass
class NodeSpec:
    """One node to run: a name for messages, its command line, and its role."""

    name: str
    argv: Sequence[str]
    main: bool = False
    log_path: Path | None = None
    env: dict[str, str] = field(default_factory=dict)


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


def last_error_line(log_path: Path | None) -> str:
    """The last line of a node's log that looks like an error, for the message."""
    if log_path is None or not log_path.exists():
        return ""
    lines = [line.strip() for line in log_path.read_text(errors="replace").splitlines() if line.strip()]
    for line in reversed(lines[-50:]):
        if "error" in line.lower():
            return line
    return ""


class Supervisor:
    """Starts `NodeSpec`s, watches them, and stops them all when one fails."""

    def __init__(
        self,
        nodes: Sequence[NodeSpec],
        domain_id: int | None = None,
        poll_s: float = 0.05,
    ) -> None:
        if not any(node.main for node in nodes):
            raise DcurError("a supervised run needs at least one main node")
        self.nodes = list(nodes)
        self.domain_id = domain_id
        self.poll_s = poll_s
        self.processes: dict[str, subprocess.Popen] = {}
        self._log_files: list = []
        self._interrupted = threading.Event()
        self.exit_codes: dict[str, int] = {}

    def start(self) -> None:
        for node in self.nodes:
            env = ros_environment(domain_id=self.domain_id)
            env.update(node.env)
            stdout = None
            if node.log_path is not None:
                node.log_path.parent.mkdir(parents=True, exist_ok=True)
                log_file = open(node.log_path, "w")  # noqa: SIM115 - closed in stop()
                self._log_files.append(log_file)
                stdout = log_file
            self.processes[node.name] = subprocess.Popen(
                list(node.argv),
                env=env,
                stdout=stdout,
                stderr=subprocess.STDOUT if stdout is not None else None,
                start_new_session=True,
                preexec_fn=prepare_child_session,
            )

    def run(self, on_poll: Callable[[], None] | None = None) -> None:
        """Run until every main node has exited 0; raise `NodeDied` on a failure.

        Afterwards `exit_codes` holds every node's exit code, so a caller can check
        that the service nodes (a logger closing its bag, say) also stopped cleanly.
        """
        self.start()
        previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
        in_main_thread = threading.current_thread() is threading.main_thread()
        if in_main_thread:
            for sig in previous:
                signal.signal(sig, lambda *_: self._interrupted.set())
        try:
            self._watch(on_poll)
        finally:
            self.exit_codes = self.stop()
            if in_main_thread:
                for sig, handler in previous.items():
                    signal.signal(sig, handler)

    def _watch(self, on_poll: Callable[[], None] | None) -> None:
        mains = {node.name for node in self.nodes if node.main}
        while True:
            if self._interrupted.is_set():
                raise KeyboardInterrupt
            for node in self.nodes:
                code = self.processes[node.name].poll()
                if code is None:
                    continue
                if node.main and code == 0:
                    mains.discard(node.name)
                    continue
                if node.main is False and not mains:
                    continue
                detail = last_error_line(node.log_path)
                message = f"node '{node.name}' died ({describe_exit(code)})"
                raise NodeDied(f"{message}: {detail}" if detail else message)
            if not mains:
                return
            if on_poll is not None:
                on_poll()
            time.sleep(self.poll_s)

    def stop(self) -> dict[str, int]:
        """SIGINT every running node, then SIGKILL what is left after the grace time."""
        for process in self.processes.values():
            if process.poll() is None:
                _signal_group(process, signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for process in self.processes.values():
            remaining = max(0.0, deadline - time.monotonic())
            try:
                process.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                _signal_group(process, signal.SIGKILL)
                process.wait()
        for log_file in self._log_files:
            log_file.close()
        self._log_files.clear()
        return {name: process.returncode for name, process in self.processes.items()}


def _signal_group(process: subprocess.Popen, sig: signal.Signals) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(process.pid, sig)
