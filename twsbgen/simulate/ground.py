"""The ground a fallen body stops on. The model has none (its pitch is free to turn), so a run
that falls is ended here: from the first sample whose |pitch| reaches the robot's ground pitch
(RobotSpec.ground_pitch: where the body touches the floor) the body lies still at that pitch,
for the rest of the run. :func:`grounded` does it to a run's outputs, :func:`grounded_states` to
its plant states, :func:`lying` to one plant state (twsbgen.sil's loop, period by period); the metrics of a fallen run cover the samples before the fall
(twsbgen.simulate.metrics), so what happens on the ground counts in none of them.
"""

from __future__ import annotations

import numpy as np

__all__ = ["touches", "contact_index", "grounded", "grounded_states", "lying"]


def touches(pitch, ground):
    """Whether ``pitch`` (rad, a number or an array) has reached the ground: |pitch| >= ground."""
    return np.abs(np.asarray(pitch, float)) >= ground


def contact_index(pitch, ground) -> int | None:
    """The first sample of ``pitch`` (N,) whose magnitude reaches ``ground`` (rad), or None."""
    hit = touches(pitch, ground)
    return int(np.argmax(hit)) if hit.any() else None


def grounded(y, ground):
    """A run's outputs y (6 x N: position, pitch, pitch_ref, torque_left, torque_right, fallen,
    as ClosedLoop.run_function gives them) with the body stopped on the ground: from the
    contact sample on, the pitch is +-``ground``, the position and pitch reference are held,
    the torques are 0 and the run is marked fallen. A copy; ``y`` itself when it never touches."""
    y = np.asarray(y, float)
    k = contact_index(y[1], ground)
    if k is None:
        return y
    y = y.copy()
    y[:, k:] = y[:, k:k + 1]
    y[1, k:] = np.sign(y[1, k]) * ground
    y[3:5, k:] = 0.0
    y[5, k:] = 1.0
    return y


def grounded_states(X, pitch_slot, ground):
    """Plant states X (N x 2n, [q, q'] per sample) stopped on the ground as :func:`grounded`
    stops the outputs: from the contact sample on, q held with the pitch at +-``ground`` and
    q' = 0."""
    X = np.asarray(X, float)
    k = contact_index(X[:, pitch_slot], ground)
    if k is None:
        return X
    X = X.copy()
    X[k:] = lying(X[k], pitch_slot, ground)
    return X


def lying(x, pitch_slot, ground):
    """The plant state x ([q, q'], 2n) of a body that has touched the ground, lying still on
    it: q with the pitch at +-``ground`` (the sign of x's pitch), q' = 0. A copy."""
    x = np.array(x, float)
    x[pitch_slot] = np.sign(x[pitch_slot]) * ground
    x[x.size // 2:] = 0.0
    return x
