"""The wheel works outside the source tree: message definitions ship inside it, bags work.

Builds a wheel from a snapshot of the repository (so the shared working tree gets no
build/ or egg-info litter), installs it with --no-deps into a fresh venv, and runs a
script there from a directory outside the repository. The fresh venv sees the main
venv's dependencies through a .pth file, which site processes after the venv's own
site-packages: `dcur_ros` is imported from the wheel, numpy/rosbags/mcap from the main
venv, and the main venv's editable-install hook (itself a .pth file there) never runs.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import sysconfig
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT = ("pyproject.toml", "README.md", "dcur_ros", "nodes", "msg_defs")

pytestmark = pytest.mark.timeout(180)

SCRIPT = textwrap.dedent(
    """
    import json, sys
    from pathlib import Path
    import numpy as np
    import dcur_ros
    from dcur_ros.bag import BagWriter, load_transitions, read_evaluations, verify_bag
    from dcur_ros.messages import get_typestore, interfaces_dir, message_names
    from dcur_ros.transitions import EvaluationResult, Transition

    out = Path(sys.argv[1])
    rng = np.random.default_rng(0)
    provenance = {"env_id": "Hopper-v5", "observation_dim": 11, "action_dim": 3, "producer": "in-process"}
    with BagWriter(out / "bag", provenance) as writer:
        states = rng.standard_normal((26, 11))
        for i in range(25):
            writer.write_transition(Transition(i, 0, i, states[i], rng.uniform(-1, 1, 3),
                                               float(i), states[i + 1], False, i == 24))
        writer.write_evaluation(EvaluationResult(0, 25, 0, (1.0, 2.0), (10, 15), 0.5))
    arrays = load_transitions(out / "bag")
    print(json.dumps({
        "dcur_ros": dcur_ros.__file__,
        "interfaces": str(interfaces_dir()),
        "interfaces_is_symlink": interfaces_dir().is_symlink(),
        "msg_files": sorted(p.name for p in (interfaces_dir() / "msg").glob("*.msg")),
        "srv_files": sorted(p.name for p in (interfaces_dir() / "srv").glob("*.srv")),
        "registered": all(name in get_typestore().types for name in message_names()),
        "count": len(arrays),
        "rewards": arrays.rewards.tolist(),
        "truncated_last": bool(arrays.truncated[-1]),
        "evaluations": len(read_evaluations(out / "bag")),
        "verify_ok": verify_bag(out / "bag").ok,
        "rclpy": "rclpy" in sys.modules,
    }))
    """
)


def run(argv: list[str], **kwargs) -> subprocess.CompletedProcess:
    result = subprocess.run(argv, capture_output=True, text=True, timeout=120, **kwargs)
    assert result.returncode == 0, f"{argv[:4]} failed:\n{result.stdout[-2000:]}\n{result.stderr[-3000:]}"
    return result


def test_wheel_ships_definitions_and_writes_bags(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in SNAPSHOT:
        path = ROOT / name
        if path.is_dir():
            # symlinks=True keeps dcur_ros/messages/interfaces a relative symlink, as in git.
            shutil.copytree(path, src / name, symlinks=True, ignore=ignore)
        else:
            shutil.copy2(path, src / name)
    assert (src / "dcur_ros" / "messages" / "interfaces").is_symlink()

    dist = tmp_path / "dist"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
         "--disable-pip-version-check", "-q", "-w", str(dist), str(src)])
    (wheel,) = dist.glob("dcur_ros-*.whl")

    venv = tmp_path / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)])
    python = venv / "bin" / "python"
    run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps", "--no-index",
         "--disable-pip-version-check", "-q", str(wheel)])
    site = Path(run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"])
                .stdout.strip())
    (site / "zz_main_venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")

    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    result = run([str(python), "-c", SCRIPT, str(work)], cwd=work, env=env)
    report = json.loads(result.stdout.strip().splitlines()[-1])

    assert Path(report["dcur_ros"]).is_relative_to(site), report["dcur_ros"]
    interfaces = Path(report["interfaces"])
    assert interfaces.is_relative_to(site) and not report["interfaces_is_symlink"]
    canonical = ROOT / "msg_defs" / "dcur_interfaces"
    assert report["msg_files"] == sorted(p.name for p in (canonical / "msg").glob("*.msg"))
    assert report["srv_files"] == sorted(p.name for p in (canonical / "srv").glob("*.srv"))
    shipped = (interfaces / "msg" / "Transition.msg").read_text()
    assert shipped == (canonical / "msg" / "Transition.msg").read_text()
    assert report["registered"] and report["verify_ok"] and not report["rclpy"]
    assert report["count"] == 25 and report["rewards"] == [float(i) for i in range(25)]
    assert report["truncated_last"] and report["evaluations"] == 1

    for script in ("dcur", "dcur-simulator", "dcur-logger", "dcur-teacher", "dcur-player", "dcur-student",
                   "dcur-policy"):
        assert (venv / "bin" / script).is_file(), script
