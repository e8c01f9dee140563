"""`TransitionCheck`: what a receiver refuses before it keeps a transition (no ROS)."""

from __future__ import annotations

import numpy as np
import pytest

from dcur_ros.messages.checks import InvalidTransition, TransitionCheck
from dcur_ros.transitions import random_arrays


def test_time_ordered_data_passes_in_any_batching():
    arrays = random_arrays(1000, 5, 2, episode_length=300)
    whole, pieces = TransitionCheck(5, 2, "t"), TransitionCheck(5, 2, "t")
    whole.check(arrays)
    for start in range(0, 1000, 137):
        pieces.check(arrays.take(np.arange(start, min(start + 137, 1000)), start))
    assert whole.last == pieces.last == (3, 99)


def test_a_reset_before_the_episode_ends_is_allowed_but_a_skipped_step_is_not():
    check = TransitionCheck(5, 2, "t")
    arrays = random_arrays(10, 5, 2)
    arrays.episode[5:], arrays.step[5:] = 1, np.arange(5)  # the driver reset after step 4
    check.check(arrays)
    bad = random_arrays(10, 5, 2, first_index=10)
    bad.episode[:], bad.step[:] = 1, np.arange(6, 16)  # step 5 of episode 1 is missing
    with pytest.raises(InvalidTransition, match="transition 10 is step 6 of episode 1, which does not "
                                                "follow step 4 of episode 1"):
        check.check(bad)


@pytest.mark.parametrize("column", ["observations", "actions", "rewards", "next_observations"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_value_that_is_not_finite_names_its_row(column, value):
    arrays = random_arrays(50, 5, 2, first_index=100)
    getattr(arrays, column)[17] = value
    expected = f"transition 117 has a .* value that is not finite \\({value}\\)"
    with pytest.raises(InvalidTransition, match=expected):
        TransitionCheck(5, 2, "t").check(arrays)


def test_sizes_must_be_the_environments():
    with pytest.raises(InvalidTransition, match="observation size 5 and action size 2, the environment's are "
                                                "11 and 3"):
        TransitionCheck(11, 3, "t").check(random_arrays(3, 5, 2))
    learnt = TransitionCheck(None, None, "t")
    learnt.check(random_arrays(3, 5, 2))
    with pytest.raises(InvalidTransition, match="the environment's are 5 and 2"):
        learnt.check(random_arrays(3, 6, 2, first_index=3))


def test_the_first_transition_starts_an_episode_unless_it_continues_a_bag():
    arrays = random_arrays(5, 5, 2)
    arrays.step[:] = np.arange(3, 8)
    with pytest.raises(InvalidTransition, match="transition 0 is step 3 of episode 0, which does not "
                                                "follow the first transition"):
        TransitionCheck(5, 2, "t").check(arrays)
    appended = random_arrays(5, 5, 2, first_index=40)
    appended.step[:] = np.arange(3, 8)
    TransitionCheck(5, 2, "t").check(appended)  # an appended bag: the row before it is not known here


def test_data_out_of_time_order_is_checked_for_sizes_and_values_only():
    arrays = random_arrays(100, 5, 2)
    order = np.argsort(arrays.rewards, kind="stable")
    shuffled = arrays.take(order, 0)
    with pytest.raises(InvalidTransition):
        TransitionCheck(5, 2, "t").check(shuffled)
    TransitionCheck(5, 2, "t", in_time_order=False).check(shuffled)
    shuffled.rewards[3] = np.nan
    with pytest.raises(InvalidTransition, match="not finite"):
        TransitionCheck(5, 2, "t", in_time_order=False).check(shuffled)
