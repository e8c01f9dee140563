"""How torch computes for a run: its thread count, and subnormal numbers flushed to zero.

Why flush subnormals. Adam keeps a first moment per weight,

    m <- beta1 * m + (1 - beta1) * g,        beta1 = 0.9,

and the weights into a ReLU unit that is inactive on the whole minibatch get g = 0, so
their m shrinks by 0.9 a step. Float32 has normal numbers down to 1.2e-38; below that,
down to 1.4e-45, it has subnormal ones, and an m passes through that range for about
150 updates before it underflows to zero. With SpinningUp's 256x256 networks a large
share of the moments is subnormal at any time once training is under way (after 1,500
TD3 updates on random Hopper-sized minibatches, 27,627 of the 131,072 moments of the critics'
second layers and 17,851 of the 65,536 of the actor's, in one measurement), and x86
CPUs compute with subnormal operands through microcode assists, many times slower per
operation. Flushing them to zero (`torch.set_flush_denormal`: results that would be
subnormal become 0, and subnormal inputs read as 0) removes that cost; the numbers it
changes are below 1.2e-38, so the learning is the same. `benchmarks/bench_subnormals.py`
measures the difference side by side.

The mode belongs to a CPU thread. Threads inherit it from the thread that starts them, so
`make_agent` sets it before any network exists (torch's intra-op workers start with the
first parallel operation), the loops set it where they seed (`dcur_ros.teach.seed_run`,
the cohort loop), and the simulator's acting copy sets it for every segment it takes
(`dcur_ros.acting.SegmentServer`): the same computation in every process of a run, so a
run over ROS gives the same numbers as in-process. GPU kernels are not affected.
"""

from __future__ import annotations

import torch


def use_run_numerics(threads: int | None = None) -> None:
    """Flush subnormals to zero on this thread and, when given, use `threads` intra-op threads."""
    torch.set_flush_denormal(True)
    if threads is not None and torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
