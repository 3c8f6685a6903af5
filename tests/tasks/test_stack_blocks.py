"""The scripted stack is a real, upright tower of the target blocks on the platform."""

import numpy as np

from eril.tasks.demo import DemoRunner


def test_tower_is_upright_and_aligned():
    runner = DemoRunner("stack_blocks")
    variation = 2  # red, 4 blocks
    record = runner.run(variation, 5)
    assert record.success, record.failure
    task, sim = runner.task, runner.sim
    heights = sorted(task.body_pos(sim, f"target{i}")[2] - task.root_pos[2] for i in range(4))
    # Platform 0.05 m, blocks 0.05 m: centres at 0.075, 0.125, 0.175, 0.225 m.
    np.testing.assert_allclose(heights, [0.075, 0.125, 0.175, 0.225], atol=0.004)
    for i in range(4):
        z_axis = sim.data.xmat[task.body_id(f"target{i}")].reshape(3, 3)[:, 2]
        assert z_axis[2] > 0.999, f"target{i} tilted"
