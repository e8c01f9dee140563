"""Launching runs: the process environment, the supervisor, and the in-process and ROS launchers.

`execute(run)` runs a `TeachRun`, `LearnRun` or `LearnCohort` (dcur_ros.run) the way it
says: in this process, or as ROS nodes in the run's own namespace.
"""

from __future__ import annotations

from dcur_ros.run import LearnCohort, LearnRun, Run, TeachRun


def execute(run: Run | LearnCohort, show_progress: bool = True) -> int:
    """Run `run` to the end; 0 when done, 130 when interrupted (DcurError on a failure).

    Students train as a cohort (a single `LearnRun` is a cohort of one): all its members in
    one process, or over ROS with one player, one student node for every member and a
    simulator each.
    """
    # Each launcher is imported when it runs: they bring torch and gymnasium, which the CLI's
    # parsing and the nodes importing this package do not need.
    if isinstance(run, LearnRun | LearnCohort):
        if run.ros:
            from dcur_ros.launch.ros import learn_over_ros

            return learn_over_ros(run)
        from dcur_ros.launch.inprocess import learn_in_process

        learn_in_process(run, show_progress)
        return 0
    if isinstance(run, TeachRun):
        if run.ros:
            from dcur_ros.launch.ros import teach_over_ros

            return teach_over_ros(run)
        from dcur_ros.launch.inprocess import teach_in_process

        teach_in_process(run, show_progress)
        return 0
    raise TypeError(f"not a run: {type(run).__name__}")
