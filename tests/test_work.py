import numpy as np
import pytest
import torch

from eril.work import action_work, step_work, step_work_torch, trajectory_work, trajectory_work_torch


def test_step_work_hand_computed():
    q = np.array([[0.0, 0.0], [0.1, -0.2], [0.3, -0.2]])
    tau = np.array([[10.0, 5.0], [-2.0, 7.0]])
    # step 1: 10*0.1 + 5*0.2 = 2.0; step 2: 2*0.2 + 7*0 = 0.4
    np.testing.assert_allclose(step_work(tau, q), [2.0, 0.4])
    assert trajectory_work(tau, q) == pytest.approx(2.4)


def test_work_uses_absolute_values_not_power():
    # Negative torque against positive motion (braking) costs work too: |tau| |dq|, not tau dq.
    q = np.array([[0.0], [0.5], [0.0]])
    tau = np.array([[-4.0], [4.0]])
    assert trajectory_work(tau, q) == pytest.approx(4.0)
    signed = float((tau[:, 0] * np.diff(q[:, 0])).sum())
    assert signed == pytest.approx(-4.0)


def test_no_motion_no_work_even_with_torque():
    q = np.zeros((4, 7))
    tau = np.full((3, 7), 50.0)
    assert trajectory_work(tau, q) == 0.0


def test_action_work_partitions_trajectory():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(101, 7))
    tau = rng.normal(size=(100, 7))
    k = np.repeat([0, 1, 2, 3], 25)
    e = step_work(tau, q)
    e_act = action_work(e, k, 4)
    np.testing.assert_allclose(e_act.sum(), trajectory_work(tau, q))
    np.testing.assert_allclose(e_act[1], e[25:50].sum())


def test_torch_matches_numpy_batched():
    rng = np.random.default_rng(1)
    q = rng.normal(size=(3, 51, 7))
    tau = rng.normal(size=(3, 50, 7))
    expected = np.array([trajectory_work(tau[b], q[b]) for b in range(3)])
    got = trajectory_work_torch(torch.from_numpy(tau), torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    np.testing.assert_allclose(
        step_work_torch(torch.from_numpy(tau[0]), torch.from_numpy(q[0])).numpy(), step_work(tau[0], q[0]), rtol=1e-12
    )


def test_torch_mask_drops_padding():
    tau = torch.ones(2, 4, 1)
    q = torch.arange(5.0).reshape(1, 5, 1).repeat(2, 1, 1)
    mask = torch.tensor([[1, 1, 1, 1], [1, 1, 0, 0]])
    np.testing.assert_allclose(trajectory_work_torch(tau, q, mask).numpy(), [4.0, 2.0])


def test_shape_errors_are_clear():
    with pytest.raises(ValueError, match="T \\+ 1"):
        step_work(np.zeros((3, 7)), np.zeros((3, 7)))
    with pytest.raises(ValueError, match="T \\+ 1"):
        step_work_torch(torch.zeros(3, 7), torch.zeros(3, 7))
