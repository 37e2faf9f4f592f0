"""The rotation of a measurement frame against the robot's base frame (model layer): ``R_meas_base = Rz(c) Ry(b)
Rx(a)`` for angles ``(a, b, c)`` [rad], symbolic for the calibration NLP (:mod:`tdcr_nlp.model.inverse_nlp`) and
numeric for its results (:mod:`tdcr_nlp.analysis.inverse.calibration`)."""

from __future__ import annotations

import math

import casadi as ca
import numpy as np


def rotation_xyz(angles) -> ca.MX:
    """``Rz(c) Ry(b) Rx(a)`` for ``angles = (a, b, c)`` [rad] (symbolic)."""
    a, b, c = angles[0], angles[1], angles[2]
    rx = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, ca.cos(a), -ca.sin(a)), ca.horzcat(0, ca.sin(a), ca.cos(a)))
    ry = ca.vertcat(ca.horzcat(ca.cos(b), 0, ca.sin(b)), ca.horzcat(0, 1, 0), ca.horzcat(-ca.sin(b), 0, ca.cos(b)))
    rz = ca.vertcat(ca.horzcat(ca.cos(c), -ca.sin(c), 0), ca.horzcat(ca.sin(c), ca.cos(c), 0), ca.horzcat(0, 0, 1))
    return ca.mtimes(rz, ca.mtimes(ry, rx))


def rotation_matrix(angles) -> np.ndarray:
    """Numeric ``Rz(c) Ry(b) Rx(a)``, shape (3, 3), for ``angles = (a, b, c)`` [rad]."""
    a, b, c = (float(v) for v in angles)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def rotation_angles(rotation: np.ndarray) -> np.ndarray:
    """``(a, b, c)`` [rad] of ``rotation = Rz(c) Ry(b) Rx(a)`` (|b| < pi/2)."""
    rotation = np.asarray(rotation, dtype=float)
    b = -math.asin(max(-1.0, min(1.0, rotation[2, 0])))
    a = math.atan2(rotation[2, 1], rotation[2, 2])
    c = math.atan2(rotation[1, 0], rotation[0, 0])
    return np.array([a, b, c])
