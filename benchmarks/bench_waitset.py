"""Per-step cost of Pendulum-v1 through SimulatorClient, fast vs public rclpy wait path.

Run from the repo root:  .venv/bin/python benchmarks/bench_waitset.py [steps] [rounds]
Starts four simulator nodes (DCUR_RCLPY_FAST_PATH=1 or 0; one per client x server pair),
then each round runs one client process per client path, one at a time, timing `steps`
steps (after 100 warm-up steps) against a fast and a public server. Reports wall time
per step and CPU time per step of the client and of the server process.
"""
import json
import os
import signal
import statistics
import subprocess
import sys

STEPS = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
ROUNDS = int(sys.argv[2]) if len(sys.argv) > 2 else 3
PATHS = {"fast": "1", "public": "0"}
MEASURES = "CPU per simulator step, rclpy wait-set fast path against the public executor"
CLIENT = r"""
import json, os, sys, time
import numpy as np, rclpy
from dcur_nodes.common import init_ros, shutdown_ros
from dcur_nodes.transport.clients import SimulatorClient

def cpu(pid):
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

steps, targets = int(sys.argv[1]), [arg.split("=") for arg in sys.argv[2:]]
stop = init_ros()
node = rclpy.create_node("bench_client")
executor = rclpy.executors.SingleThreadedExecutor()
executor.add_node(node)
out = {}
try:
    for prefix, pid in targets:
        env = SimulatorClient(node, executor, stop, prefix)
        rng = np.random.default_rng(0)
        low, high = np.array(env.spec.action_low), np.array(env.spec.action_high)
        actions = rng.uniform(low, high, size=(steps + 100, len(low)))
        env.reset()
        for a in actions[:100]:
            if env.step(a).done:
                env.reset()
        wall, client_cpu, server_cpu = time.perf_counter(), time.process_time(), cpu(pid)
        for a in actions[100:]:
            if env.step(a).done:
                env.reset()
        out[prefix] = [(time.perf_counter() - wall) / steps, (time.process_time() - client_cpu) / steps,
                       (cpu(pid) - server_cpu) / steps, env.fast_path]
finally:
    shutdown_ros(node)
print(json.dumps(out))
"""

from benchkit import bench_environment, print_table_row  # noqa: E402

base = bench_environment()
sims = {}
try:
    for client in PATHS:
        for server in PATHS:
            prefix = f"/{client}_{server}"
            sims[prefix] = subprocess.Popen(
                [sys.executable, "-m", "dcur_nodes.simulator", "--ros-args", "-r", f"__ns:={prefix}",
                 "-p", "env_id:=Pendulum-v1"],
                env=dict(base, DCUR_RCLPY_FAST_PATH=PATHS[server]), start_new_session=True,
                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    results = {}
    for _ in range(ROUNDS):
        for client in PATHS:
            targets = [f"/{client}_{server}={sims[f'/{client}_{server}'].pid}" for server in PATHS]
            done = subprocess.run([sys.executable, "-c", CLIENT, str(STEPS), *targets], capture_output=True,
                                  env=dict(base, DCUR_RCLPY_FAST_PATH=PATHS[client]), text=True, timeout=300)
            if done.returncode:
                sys.exit(done.stdout + done.stderr)
            for prefix, row in json.loads(done.stdout.strip().splitlines()[-1]).items():
                assert row[3] is (client == "fast")
                results.setdefault(prefix, []).append(row[:3])
    print(f"{STEPS} Pendulum-v1 steps per measurement, {ROUNDS} rounds. Per step, ms: "
          "wall of each round | medians of wall, client CPU, server CPU")
    medians = {}
    for prefix, rows in results.items():
        client, server = prefix.strip("/").split("_")
        median = [statistics.median(row[i] for row in rows) * 1e3 for i in range(3)]
        print(f"client {client:6s} server {server:6s}: " + " ".join(f"{r[0] * 1e3:6.3f}" for r in rows)
              + f" | wall {median[0]:.3f}  client CPU {median[1]:.3f}  server CPU {median[2]:.3f}")
        medians[prefix] = median
    fast, public = medians["/fast_fast"], medians["/public_public"]
    print_table_row("bench_waitset", MEASURES,
                    f"client {fast[1]:.2f} vs {public[1]:.2f} ms, server {fast[2]:.2f} vs {public[2]:.2f} ms "
                    f"(fast vs public; {STEPS} steps, {ROUNDS} rounds)")
finally:
    for process in sims.values():
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGINT)
    for process in sims.values():
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
