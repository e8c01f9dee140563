"""The small experiment file the sweep, cohort and Ray tests run: one InvertedPendulum teacher, a
student block of two curricula."""

from __future__ import annotations


def tiny_experiment(name: str = "tiny", *, ros: bool = False, teacher_epochs: int = 2,
                    student_epochs: int = 2, seeds: str = '"90-91"') -> str:
    """The experiment's TOML text; `seeds` is the students' TOML value (a string range or a number)."""
    return f"""
name = "{name}"
ros = {str(ros).lower()}
[defaults]
steps_per_epoch = 500
set = ["update_after=200", "num_test_episodes=2"]
[teachers.ip]
env = "InvertedPendulum-v5"
seed = 3
epochs = {teacher_epochs}
set = ["start_steps=300", "hidden_sizes=16,16"]
[[students]]
name = "offline"
teacher = "ip"
curricula = ["all", "scale:c=1.1"]
seeds = {seeds}
epochs = {student_epochs}
set = ["hidden_sizes=16,16"]
"""


LIVE_BLOCK = """
[[students]]
name = "live"
teacher = "ip"
curricula = ["scale:c=1.0", "add:p=1K,f=0"]
seeds = 90
epochs = 2
live = true
set = ["hidden_sizes=16,16"]
"""
"""A student block that follows teacher ip live (`live = true`): two curricula that do not look ahead."""
