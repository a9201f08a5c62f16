"""The reaction split on hand trajectories: arc lengths worked out in the comments."""

import numpy as np

from model.reaction import arc_length, reaction_split, shortens

T = 0.5 * np.arange(1, 7)


def _along_x(speeds):
    """Trajectories [N, 6, 2] at constant speed along +x."""
    return np.stack([np.stack([s * T, np.zeros(6)], -1) for s in speeds])


def test_arc_length_follows_the_path_not_the_chord():
    # 1 m forward, then 1 m left and back: 3 m along, 1 m from the origin
    traj = np.array([[[1, 0], [1, 1], [1, 0], [1, 0], [1, 0], [1, 0]]], float)
    np.testing.assert_allclose(arc_length(traj), [3.0])
    np.testing.assert_allclose(arc_length(_along_x([4.0, 0.0])), [12.0, 0.0])


def test_split_holds_the_frames_where_the_expert_slows_by_a_metre():
    cv = _along_x([4.0, 4.0, 4.0, 4.0])  # 12 m in 3 s
    # the expert: 3.6 m/s (10.8 m: 1.2 m short), 3.7 m/s (11.1 m: 0.9 m short), stopped, faster
    gt = _along_x([3.6, 3.7, 0.0, 5.0])
    mask = np.ones((4, 6), bool)
    np.testing.assert_array_equal(reaction_split(gt, mask, cv), [True, False, True, False])
    mask[2, 5] = False  # an expert without a full future is not judged
    np.testing.assert_array_equal(reaction_split(gt, mask, cv), [True, False, False, False])


def test_a_plan_reacts_when_it_shortens_by_as_much():
    cv = _along_x([4.0, 4.0, 4.0])
    plans = _along_x([2.0, 3.7, 4.0])  # 6 m: reacts; 11.1 m: too little; constant velocity itself: never
    np.testing.assert_array_equal(shortens(plans, cv), [True, False, False])
    np.testing.assert_array_equal(shortens(cv, cv), [False] * 3)
