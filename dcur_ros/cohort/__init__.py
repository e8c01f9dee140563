"""Student cohorts: many students trained in one process, their networks batched together.

A cohort (`dcur_ros.run.LearnCohort`) is a set of students that share the teacher data,
the algorithm, every hyperparameter but the seed, the online percentage and the loop
clock, and differ in curriculum and seed. The sweep of the paper (curricula x seeds
5 ... for one teacher and algorithm) is one cohort; `dcur learn --seeds 90-94
--curriculum all,scale:c=1.1` and `dcur_ros.launch.execute(LearnCohort.create(...))`
build and run one.

The members are the members of one agent (`dcur_ros.algos.make_agent(algo, spec, config,
seeds)`: TD3, SAC and BCQ are each written once, over a member axis, and a single run is
an agent of one member). This package holds what only a cohort of several needs:

- `data`: the teacher data held once, each member's window (`InProcessCohortData`, or
  `GatedCohortData` over the ROS player's union-gated feed) and each member's minibatch
  (`CohortSampler`);
- the loop is the students' one loop, `dcur_ros.learn.run_students` (a single student is a
  cohort of one), checkpointed and resumed through `CohortState` (a cohort's files:
  `dcur_ros.results.cohort_resume`); its test episodes are `dcur_ros.evaluation.evaluate_members`;
- `schedule`: the members' curricula and their union, which the ROS player releases by.

Random streams, per member (`dcur_ros.algos.agent`): numpy `default_rng(seed)` for
exploration noise and minibatch indices; the agent's torch generators of the member for its
torch noise and BCQ's acting latents; its own online environment (seed) and test
environment (seed + 10000). No stream is shared.

Equivalence (tested in tests/test_cohort.py and tests/test_cohort_ros.py): on CPU every
member's progress.csv (wall time aside), test_returns.csv and policy.pt equal those of its
single run exactly, in-process and over ROS. Why: member m's gradient is that of its own
loss (the members' losses are summed), Adam and Polyak averaging are element-wise and get
each member's block as a tensor of its own, torch's CPU batched products compute each
member's matrix as the member alone does (`dcur_ros.algos.nets`), and each member draws
the same random numbers in the same order. This holds for torch's CPU kernels as of torch
2.13 with one thread (`torch_threads` 1, the default). On a GPU (`--device cuda`) the
cuBLAS batched kernels and CUDA random streams differ from the CPU ones: a GPU cohort is a
valid run of the same algorithm, close to but not bitwise equal to the CPU runs (not
tested here: this project's CI has no GPU).

On a GPU, acting and evaluation cost one host sync per environment step (the actions'
device-to-host copy; observations go up through a pinned buffer without a sync), the
epoch's statistics one sync per epoch, and minibatches go up through a ring of pinned
buffers without syncing.
"""
