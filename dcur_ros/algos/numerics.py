"""How torch computes for a run: its thread count, and subnormal numbers flushed to zero.

Why flush subnormals. Adam keeps a first moment per weight, m <- beta1 m + (1 - beta1) g
with beta1 = 0.9, and the weights into a ReLU unit inactive on the whole minibatch get
g = 0, so their m shrinks by 0.9 a step and spends about 150 updates among float32's
subnormal numbers (1.4e-45 to 1.2e-38) before it underflows to zero. Once training is
under way a large share of the moments is subnormal, and x86 CPUs compute with subnormal
operands through microcode assists, many times slower. Flushing them to zero
(`torch.set_flush_denormal`) removes that cost and changes only numbers below 1.2e-38,
so the learning is the same; `benchmarks/bench_subnormals.py` measures the difference.

The mode belongs to a CPU thread and is inherited by the threads it starts, so `make_agent`
sets it before any network exists (before torch's intra-op workers start), the loops where
they seed (`dcur_ros.teach.seed_run`) and the simulator's acting copy for every segment
(`dcur_ros.acting.SegmentServer`): every process of a run computes alike. GPUs are unaffected.
"""

from __future__ import annotations

import torch


def use_run_numerics(threads: int | None = None) -> None:
    """Flush subnormals to zero on this thread and, when given, use `threads` intra-op threads."""
    torch.set_flush_denormal(True)
    if threads is not None and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
