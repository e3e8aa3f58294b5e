"""Fixtures shared by the guidance tests: one planner and one reference per session.

Building the casadi solvers (~0.2 s) and the cvxpy problem (~2 s) once keeps the suite
fast; the planner's warm-start memory is reset where a test needs a cold solve.
"""

import numpy as np
import pytest

from guidance.divert import DivertPlanner
from guidance.types import NavState
from guidance.vehicle import VehicleParams

START_R_W = (-400.0, 0.0, 400.0)
START_V_W = (7.0, 0.0, -7.0)
ILS_COM_W = np.array([0.0, 0.0, 1.3])  # centre of mass at touchdown, 1.3 m above the pads


def make_state(r_W=START_R_W, v_W=START_V_W, mass_kg=1000.0, t_s=0.0) -> NavState:
    return NavState(
        t_s,
        np.array(r_W, float),
        np.array(v_W, float),
        np.array([1.0, 0, 0, 0]),
        np.zeros(3),
        mass_kg,
    )


@pytest.fixture(scope="session")
def vehicle():
    return VehicleParams()


@pytest.fixture(scope="session")
def planner(vehicle):
    return DivertPlanner(vehicle)


@pytest.fixture(scope="session")
def reference(vehicle, planner):
    pytest.importorskip("cvxpy", reason="pip install -e '.[test]'")
    from guidance.reference import ConvexReference

    return ConvexReference(vehicle, planner.n_nodes)
