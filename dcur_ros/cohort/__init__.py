"""Student cohorts: many students trained in one process, their networks batched together.

A cohort (`dcur_ros.run.LearnCohort`) is a set of students that share the teacher data,
the algorithm, every hyperparameter but the seed, the online percentage and the loop
clock, and differ in curriculum and seed. The sweep of the paper (curricula x seeds
5 ... for one teacher and algorithm) is one cohort; `dcur learn --seeds 90-94
--curriculum all,scale:c=1.1` and `dcur_ros.launch.execute(LearnCohort.create(...))`
build and run one.

Layout:

- `nets`: the members' networks stacked along a leading member axis (weights (M, ...)),
  applied with batched matrix products (`member_linear`, `StackedTwinQ`, ...);
- `optim`: Adam and the Polyak average over the stacked parameters, member by member;
- `agents`: TD3, SAC and BCQ for a cohort (`make_cohort_agent`), the update of each the
  single agent's line by line; acting for all members in one call;
- `data`: the teacher data held once, each member's window (`InProcessCohortData`, or
  `GatedCohortData` over the ROS player's union-gated feed) and each member's minibatch
  (`CohortSampler`);
- `evaluation`: every member's test episodes stepped together, one batched forward per step;
- `loop`: `run_cohort`, `dcur_ros.learn.run_student` for every member at once, checkpointed
  and resumed through `CohortState` (the files: `dcur_ros.results.cohort_resume`);
- `schedule`: the members' curricula and their union, which the ROS player releases by.

Random streams, per member: numpy `default_rng(seed)` for exploration noise and minibatch
indices; `torch.Generator` seeded with the seed for the agent's torch noise (what its
single run draws from the global torch generator after `seed_run`), in the same order;
BCQ's acting latents from a generator seeded as the single agent's `act_generator`; its
own online environment (seed) and test environment (seed + 10000). No stream is shared.

Equivalence (tested in tests/test_cohort.py and tests/test_cohort_ros.py): on CPU every
member's progress.csv (wall time aside), test_returns.csv and policy.pt equal those of its
single run exactly, for a cohort of one and for larger cohorts alike, in-process and over
ROS. Why: (1) member m's gradient is that of its own loss (the members' losses are summed;
each partial derivative is 1), and Adam and Polyak averaging are element-wise, so one
optimizer step over stacked parameters is M independent ones; (2) torch's CPU batched
products compute each member's matrix with the gemm the single agent's `addmm`/`mm` uses
(`nets.member_linear` falls back to the single op per member where bmm would not: tiny
products and vector-shaped weights), element-wise ops and per-member reductions give the
same values wherever a member sits, and the kernels whose result depends on the position
in the tensor (fused Adam, lerp: vectorised body with a scalar tail; softplus) are handed
each member's block as a tensor of its own; (3) each member draws the same random numbers
in the same order. This holds for torch's CPU kernels as of torch 2.13 with one thread
(`torch_threads` 1, the default; with more threads a single run's own results depend on
the thread count). On a GPU (`--device cuda`) the cuBLAS batched kernels and CUDA random
streams differ from the CPU ones: a GPU cohort is a valid run of the same algorithm, close
to but not bitwise equal to the CPU runs (not tested here: this project's CI has no GPU).

On a GPU, acting and evaluation cost one host sync per environment step (the actions'
device-to-host copy; observations go up through a pinned buffer without a sync), the
epoch's statistics one sync per epoch, and minibatches go up through a ring of pinned
buffers without syncing.
"""
