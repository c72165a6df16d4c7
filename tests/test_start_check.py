"""reach_drake.start_check: the summaries of how far from rest attempts started."""

import pytest

from reach_drake.start_check import OFF_REST_RAD, summary, summary_of_groups


def test_summary_counts_attempts_and_those_off_rest():
    s = summary([0.01, None, OFF_REST_RAD + 0.05, float("nan"), 0.1])
    assert s["attempts"] == 3 and s["off_rest"] == 1
    assert s["max_start_from_rest_rad"] == pytest.approx(OFF_REST_RAD + 0.05)
    assert summary([])["max_start_from_rest_rad"] is None


def test_groups_keep_their_own_counts_and_the_largest_maximum():
    # three items: attempted 2, 0 and 3 times, one attempt of the last started off rest
    s = summary_of_groups([0.02, None, OFF_REST_RAD + 0.1], [2, 0, 3], [0, 0, 1])
    assert (s["attempts"], s["off_rest"]) == (5, 1)
    assert s["max_start_from_rest_rad"] == pytest.approx(OFF_REST_RAD + 0.1)
    assert s.keys() == summary([0.1]).keys()
    with pytest.raises(ValueError, match="2 maxima, 3 attempt counts"):
        summary_of_groups([0.1, 0.2], [1, 1, 1], [0, 0])
