"""Student cohorts: many students trained in one process, their networks batched together.

A cohort (`dcur_ros.run.LearnCohort`) is a set of students that share the teacher data,
the algorithm, every hyperparameter but the seed, the online percentage and the loop
clock, and differ in curriculum and seed; `dcur learn --seeds 90-94 --curriculum
all,scale:c=1.1` builds one. Its students are the members of one agent
(`dcur_ros.algos.make_agent`), and its loop is the students' one loop
(`dcur_ros.learn.run_students`). This package holds what only a cohort of several needs:

- `data`: the teacher data held once, each member's window and minibatch;
- `schedule`: the members' curricula and their union, which the ROS player releases by.

Each member has its own random streams and environments, so on CPU its files equal those
of its single run exactly, in-process and over ROS (`dcur_ros.algos.nets` and
`dcur_ros.algos.agent` say why); on a GPU a cohort is close to them, not bitwise equal.
"""
