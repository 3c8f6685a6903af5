import numpy as np

from eril.data.keyframes import keypoint_discovery, tick_frames
from eril.sim.executor import TICK_STEPS
from eril.tasks.demo import DemoRunner


def frames(moving: list[bool], grip: list[int]):
    qd = np.array([[0.5 if m else 0.0] * 7 for m in moving])
    return qd, np.array(grip, dtype=bool)


def test_gripper_change_and_last_frame_are_keyframes():
    qd, grip = frames([True] * 10, [1, 1, 1, 1, 0, 0, 0, 0, 0, 0])
    assert keypoint_discovery(qd, grip) == [4, 9]


def test_stop_is_a_keyframe_once_per_buffer():
    moving = [True] * 5 + [False] * 7 + [True] * 5
    qd, grip = frames(moving, [1] * 17)
    # stopped at 5; the 4-frame buffer suppresses 6..9; stopped again at 10 (still still)
    assert keypoint_discovery(qd, grip) == [5, 10, 16]


def test_adjacent_last_keyframes_are_merged():
    qd, grip = frames([True] * 6, [1, 1, 1, 1, 1, 0])
    assert keypoint_discovery(qd, grip) == [5]


def test_stop_needs_a_steady_gripper():
    moving = [True] * 4 + [False] * 2 + [True] * 4
    qd, grip = frames(moving, [1, 1, 1, 1, 1, 0, 0, 0, 0, 0])
    assert keypoint_discovery(qd, grip) == [5, 9]  # the stop at 4 is not taken: gripper changes at 5


def test_recovers_the_waypoint_boundaries_of_scripted_demos():
    runner = DemoRunner("push_buttons")
    for seed in range(3):
        record = runner.run(seed * 7 % 50, seed)
        qd, grip = tick_frames(
            np.concatenate([ka.result.trace.qd for ka in record.key_actions]),
            np.concatenate([ka.result.trace.fingers for ka in record.key_actions]),
            np.zeros(7),
            np.full(2, 0.04),
        )
        found = np.array(keypoint_discovery(qd, grip))
        boundaries = np.cumsum([ka.result.n_steps for ka in record.key_actions]) / TICK_STEPS
        # Every waypoint boundary is found (within three ticks: the arm stops, then settles) ...
        for b in boundaries:
            assert np.min(np.abs(found - b)) <= 3.0, (found, boundaries)
        # ... and every keyframe sits at a boundary: an arm stop or a gripper change at the end of
        # a key action (the settle and gripper phases last a few ticks), never mid-motion.
        for f in found:
            assert np.min(np.abs(boundaries - f)) <= 8.0, (found, boundaries)
