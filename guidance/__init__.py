"""Flight software: divert guidance and the vehicle controller (casadi, numpy).

Public API: VehicleParams, NavState, Plan, Command, DivertPlanner, PlannerConfig,
Controller, AttitudeController. The convex reference (guidance.reference) and the
benchmark (guidance.bench) need the bench extra: pip install -e '.[bench]'.
"""

from guidance.attitude import AttitudeController
from guidance.controller import Controller
from guidance.divert import DivertPlanner, PlannerConfig
from guidance.types import Command, NavState, Plan
from guidance.vehicle import VehicleParams

__all__ = [
    "AttitudeController",
    "Command",
    "Controller",
    "DivertPlanner",
    "NavState",
    "Plan",
    "PlannerConfig",
    "VehicleParams",
]
