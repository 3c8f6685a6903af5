"""Time-parameterisation of joint paths under velocity and acceleration limits (toppra).

A path of joint waypoints becomes a reference trajectory sampled at the physics rate:
q_ref(t), qd_ref(t), what the joint controller tracks.
"""

from __future__ import annotations

import logging

import numpy as np
import toppra
import toppra.algorithm
import toppra.constraint

from eril.errors import InvalidActionError

logging.getLogger("toppra").setLevel(logging.WARNING)


class TimingError(InvalidActionError):
    """toppra could not time-parameterise the path a key action asked for.

    An invalid action, like an unreachable target: the episode that issued it ends as a failure
    with this reason, and the process goes on (a policy's odd path must never end a whole run).
    """


def _dedupe(path: np.ndarray, min_step: float = 1e-6) -> np.ndarray:
    keep = [0]
    for i in range(1, len(path)):
        if np.linalg.norm(path[i] - path[keep[-1]]) > min_step:
            keep.append(i)
    return path[keep]


def densify(path: np.ndarray, max_step: float = 0.05) -> np.ndarray:
    """Insert points along each segment so that no step exceeds ``max_step`` rad (inf-norm).

    Keeps a spline through the points close to the piecewise-linear path, which is what a
    collision-checked plan guarantees to be free.
    """
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(1, int(np.ceil(np.abs(b - a).max() / max_step)))
        for s in range(1, n + 1):
            out.append(a + (b - a) * s / n)
    return np.asarray(out)


def time_parameterize(
    path: np.ndarray, qd_max: np.ndarray, qdd_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """Time-optimal trajectory through ``path`` (N, J) [rad], starting and ending at rest.

    Returns q_ref (T, J) [rad] and qd_ref (T, J) [rad/s] at times dt, 2 dt, ..., T dt; the last
    sample is the path's end. An empty trajectory (T = 0) when the path has no length.
    """
    path = _dedupe(np.asarray(path, dtype=np.float64))
    if len(path) < 2:
        return np.zeros((0, path.shape[1])), np.zeros((0, path.shape[1]))
    if not np.all(np.isfinite(path)):
        raise TimingError("the joint path has non-finite waypoints")
    try:
        return _parameterize(path, qd_max, qdd_max, dt)
    except TimingError:
        raise
    except Exception as exc:  # toppra / scipy / qpOASES raise assorted types for degenerate paths
        raise TimingError(f"toppra failed on a {len(path)}-point path: {type(exc).__name__}: {exc}") from exc


def _parameterize(
    path: np.ndarray, qd_max: np.ndarray, qdd_max: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    ss = arc / arc[-1]
    if len(path) == 2:
        spline = toppra.SplineInterpolator(ss, path, bc_type="natural")
    else:
        spline = toppra.SplineInterpolator(ss, path, bc_type="clamped")
    constraints = [
        toppra.constraint.JointVelocityConstraint(np.column_stack([-qd_max, qd_max])),
        toppra.constraint.JointAccelerationConstraint(np.column_stack([-qdd_max, qdd_max])),
    ]
    gridpoints = np.linspace(0.0, 1.0, max(50, min(400, 4 * len(path))))
    instance = toppra.algorithm.TOPPRA(constraints, spline, gridpoints=gridpoints, parametrizer="ParametrizeConstAccel")
    trajectory = instance.compute_trajectory(0.0, 0.0)
    if trajectory is None:
        raise TimingError("toppra found no feasible time-parameterisation for the path")
    duration = float(trajectory.duration)
    n = max(1, int(np.ceil(duration / dt)))
    times = np.minimum(np.arange(1, n + 1) * dt, duration)
    q_ref = np.asarray(trajectory(times))
    qd_ref = np.asarray(trajectory(times, 1))
    if not (np.all(np.isfinite(q_ref)) and np.all(np.isfinite(qd_ref))):
        raise TimingError("toppra returned a non-finite trajectory for the path")
    q_ref[-1] = path[-1]
    qd_ref[-1] = 0.0
    return q_ref, qd_ref
