"""The supervisor stops every node when one dies, and names it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dcur_ros.errors import NodeDied
from dcur_ros.launch.supervisor import NodeSpec, Supervisor
from tests.helpers.project import ROOT

pytestmark = pytest.mark.timeout(60)


def python(code: str) -> list[str]:
    return [sys.executable, "-c", code]


def test_a_dying_node_stops_the_others(tmp_path):
    nodes = [
        NodeSpec("sleeper", python("import time; time.sleep(60)"), log_path=tmp_path / "sleeper.log"),
        NodeSpec("crasher", python("import sys, time; time.sleep(0.5); print('error: disk on fire'); "
                                   "sys.exit(3)"), log_path=tmp_path / "crasher.log"),
        NodeSpec("main", python("import time; time.sleep(60)"), main=True),
    ]
    supervisor = Supervisor(nodes)
    with pytest.raises(NodeDied, match=r"node 'crasher' died \(exit code 3\): error: disk on fire"):
        supervisor.run()
    assert all(p.poll() is not None for p in supervisor.processes.values())


def test_main_nodes_finishing_stops_the_services_cleanly(tmp_path):
    nodes = [
        NodeSpec("service", python(
            "import signal, sys, time\n"
            "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
            "time.sleep(60)")),
        NodeSpec("main", python("import time; time.sleep(0.5)"), main=True),
    ]
    supervisor = Supervisor(nodes)
    supervisor.run()
    assert supervisor.exit_codes == {"service": 0, "main": 0}


def test_a_killed_main_node_is_reported_with_its_signal():
    suicide = python("import os, signal; os.kill(os.getpid(), signal.SIGKILL)")
    supervisor = Supervisor([NodeSpec("main", suicide, main=True)])
    with pytest.raises(NodeDied, match="node 'main' died \\(killed by SIGKILL\\)"):
        supervisor.run()


def test_services_get_localhost_discovery(tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_AUTOMATIC_DISCOVERY_RANGE", raising=False)
    out = tmp_path / "env.txt"
    code = f"import os; open({str(out)!r}, 'w').write(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])"
    Supervisor([NodeSpec("main", python(code), main=True)], domain_id=42).run()
    assert out.read_text() == "LOCALHOST"


def _in_an_autogroup() -> bool:
    """Whether this process is scheduled by autogroup: Linux prints nothing in
    /proc/self/autogroup for a task whose CPU cgroup is not the root (a container, say)."""
    try:
        return bool(Path("/proc/self/autogroup").read_text().strip())
    except OSError:
        return False


@pytest.mark.skipif(not _in_an_autogroup(), reason="not scheduled by autogroup here")
def test_a_niced_supervisor_starts_nodes_whose_session_keeps_its_niceness(tmp_path):
    """Each node runs in a session of its own, so in an autogroup of its own; the group must
    carry the niceness too, or `nice -n 19` would not lower the node against other sessions."""
    out = tmp_path / "autogroup.txt"
    node = python(f"import pathlib; pathlib.Path({str(out)!r}).write_text("
                  "pathlib.Path('/proc/self/autogroup').read_text())")
    parent = ("import sys; from dcur_ros.launch.supervisor import NodeSpec, Supervisor; "
              f"Supervisor([NodeSpec('main', {node!r}, main=True)]).run()")
    subprocess.run(["nice", "-n", "7", sys.executable, "-c", parent], check=True, timeout=30, cwd=ROOT)
    own_group = Path("/proc/self/autogroup").read_text().split()[0]
    group, _, niceness = out.read_text().split()
    assert group != own_group and niceness == "7"
