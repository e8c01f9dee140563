"""The gradient update against this CPU's own matrix-product ceiling, on one thread.

For each algorithm and member count M, one update of `make_agent(algo, spec, config,
seeds)` runs once under a dispatch mode that records every matrix product it executes
(mm, addmm, bmm, baddbmm: forward and backward alike) with its shapes. The FLOPs of the
update are counted from those shapes (2 * m * k * n per product, times the batch of a
batched product) and printed. (The critics' one-output layer runs forward as a product and
a sum, not a matrix product: its 2 * rows * width FLOPs, about 0.1% of an update's, are not
counted.) Each distinct product is then timed alone, best of several repeats, which gives
this CPU's attainable GFLOP/s at that shape; the update's ceiling is its FLOPs over the time
its products would take at those rates. Finally the update
itself is timed (best of repeats, as the products are: other work on the machine can
only lengthen either), and the achieved GFLOP/s is reported as a fraction of the ceiling.
Everything runs in one process on one thread, side by side.

    python benchmarks/bench_roofline.py [--env Hopper-v5] [--algos td3,sac,bcq] [--members 1,5,20]

Each result row is printed in the format of the per-case table in docs/benchmarks.md, then
the benchmark's one-line row of the main table.
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from collections import Counter
from pathlib import Path
from types import SimpleNamespace

import torch
from torch.utils._python_dispatch import TorchDispatchMode

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchkit import commit, cpu_model, print_table_row  # noqa: E402
from dcur_ros.algos import make_agent  # noqa: E402
from dcur_ros.algos.numerics import use_run_numerics  # noqa: E402
from dcur_ros.sim import env_spec_of, make_env  # noqa: E402

MEASURES = "an update's achieved GFLOP/s against this CPU's matrix-product ceiling"
aten = torch.ops.aten
PRODUCTS = {aten.mm.default, aten.addmm.default, aten.bmm.default, aten.baddbmm.default}


class ProductRecorder(TorchDispatchMode):
    """Counts the matrix products dispatched, by (op, shapes of its operands)."""

    def __init__(self) -> None:
        super().__init__()
        self.products: Counter[tuple] = Counter()

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        if func in PRODUCTS:
            shapes = tuple(tuple(a.shape) if isinstance(a, torch.Tensor) else a for a in args)
            self.products[(func, shapes)] += 1
        return func(*args, **(kwargs or {}))


def product_flops(func: object, shapes: tuple) -> int:
    """2 m k n of one product (times its batch for bmm / baddbmm)."""
    if func in (aten.mm.default, aten.bmm.default):
        a, b = shapes[0], shapes[1]
    else:
        a, b = shapes[1], shapes[2]
    batch = a[0] if len(a) == 3 else 1
    m, k, n = a[-2], a[-1], b[-1]
    return 2 * batch * m * k * n


def time_product(func: object, shapes: tuple, repeats: int) -> float:
    """Best seconds of one product at these shapes, with fresh random operands."""
    operands = [torch.randn(shape) if isinstance(shape, tuple) else shape for shape in shapes]
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(20):
            func(*operands)
        best = min(best, (time.perf_counter() - start) / 20)
    return best


def random_batch(members: int, rows: int, obs_dim: int, act_dim: int) -> SimpleNamespace:
    obs, act = (members, rows, obs_dim), (members, rows, act_dim)
    return SimpleNamespace(obs=torch.randn(obs), act=torch.rand(act) * 2 - 1, obs2=torch.randn(obs),
                           rew=torch.randn(members, rows), done=torch.zeros(members, rows))


def roofline(algo: str, env_id: str, members: int, updates: int, repeats: int) -> dict[str, float]:
    env = make_env(env_id)
    spec = env_spec_of(env, env_id)
    env.close()
    agent = make_agent(algo, spec, None, list(range(members)))
    batch = random_batch(members, agent.batch_size, spec.observation_dim, spec.action_dim)
    # Two updates: TD3 updates its actor every other step, so a pair is its average update.
    recorder = ProductRecorder()
    with recorder:
        agent.update(batch, 0)
        agent.update(batch, 1)
    alone = {product: time_product(*product, repeats) for product in recorder.products}
    flops = sum(product_flops(*product) * count for product, count in recorder.products.items()) / 2
    ideal_s = sum(alone[product] * count for product, count in recorder.products.items()) / 2
    peak = max(product_flops(*product) / seconds for product, seconds in alone.items())
    for step in range(10):
        agent.update(batch, step)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        for step in range(updates):
            agent.update(batch, step)
        samples.append((time.perf_counter() - start) / updates)
    update_s = min(samples)
    return {"flops": flops, "products": sum(recorder.products.values()) / 2, "ceiling": flops / ideal_s,
            "peak": peak, "achieved": flops / update_s, "updates_per_s": 1 / update_s,
            "batch": agent.batch_size}


def fraction_summary(case: str, fractions: list[tuple[int, float]]) -> str:
    """"TD3 Hopper-v5: 38% of the ceiling at M=1, 44% at 5", from (members, fraction) pairs."""
    (members, fraction), *rest = fractions
    return (f"{case}: {fraction:.0%} of the ceiling at M={members}"
            + "".join(f", {f:.0%} at {m}" for m, f in rest))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="Hopper-v5")
    parser.add_argument("--algos", default="td3,sac,bcq")
    parser.add_argument("--members", default="1,5,20")
    parser.add_argument("--updates", type=int, default=50, help="updates per timed repeat")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    torch.set_num_threads(1)
    use_run_numerics()
    date, machine, sha = datetime.date.today().isoformat(), cpu_model(), commit()
    print(f"# one thread; {args.env}; each algorithm's default batch (B) and networks; "
          f"torch {torch.__version__}")
    print("| benchmark | case | MFLOP per update (products) | ceiling GFLOP/s (peak shape) "
          "| achieved GFLOP/s | fraction | updates/s | date | machine | commit |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    fractions: dict[str, list[tuple[int, float]]] = {}
    for algo in args.algos.split(","):
        for members in (int(m) for m in args.members.split(",")):
            r = roofline(algo, args.env, members, args.updates, args.repeats)
            print(f"| bench_roofline | {algo} {args.env} M={members} B={r['batch']} "
                  f"| {r['flops'] / 1e6:.1f} ({r['products']:.0f}) "
                  f"| {r['ceiling'] / 1e9:.1f} ({r['peak'] / 1e9:.1f}) | {r['achieved'] / 1e9:.1f} "
                  f"| {r['achieved'] / r['ceiling']:.0%} | {r['updates_per_s']:.1f} "
                  f"| {date} | {machine} | {sha} |", flush=True)
            fractions.setdefault(algo, []).append((members, r["achieved"] / r["ceiling"]))
    print_table_row("bench_roofline", MEASURES,
                    "; ".join(fraction_summary(f"{algo.upper()} {args.env}", cases)
                              for algo, cases in fractions.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
