"""Vehicle parameters the guidance needs (DESIGN.md section 4a defaults)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class VehicleParams:
    """Mass, engine, constraint and actuator parameters of the lander.

    Attributes:
        dry_mass_kg: mass with empty tanks.
        propellant_kg: propellant on board at the start of the approach.
        thrust_max_N: maximum main-engine thrust.
        throttle_min: minimum throttle as a fraction of thrust_max_N (the engine cannot
            run below it; it is either off or in [throttle_min, 1] * thrust_max_N).
        isp_s: specific impulse.
        g0_mps2: standard gravity used with isp_s.
        gravity_mps2: lunar surface gravity (acts along -z_W).
        max_tilt_deg: thrust pointing cone half-angle from vertical.
        glide_slope_deg: minimum elevation of the vehicle above the horizon, seen from
            the landing point.
        max_speed_mps: speed limit along the powered descent.
        torque_max_Nm: attitude-control torque limit, per body axis.
        inertia_kgm2: diagonal inertia (Ixx, Iyy, Izz) about the centre of mass.
        h_term_m: height of the terminal gate above the touchdown point of the centre of
            mass; below it the vehicle descends vertically at v_td_mps.
        v_td_mps: terminal vertical descent speed (positive number).
    """

    dry_mass_kg: float = 700.0
    propellant_kg: float = 300.0
    thrust_max_N: float = 4500.0
    throttle_min: float = 0.3
    isp_s: float = 320.0
    g0_mps2: float = 9.80665
    gravity_mps2: float = 1.62
    max_tilt_deg: float = 30.0
    glide_slope_deg: float = 10.0
    max_speed_mps: float = 30.0
    torque_max_Nm: float = 500.0
    inertia_kgm2: tuple[float, float, float] = (800.0, 800.0, 1000.0)
    h_term_m: float = 12.0
    v_td_mps: float = 0.9

    @property
    def wet_mass_kg(self) -> float:
        """Mass at the start of the approach (dry + propellant)."""
        return self.dry_mass_kg + self.propellant_kg

    @property
    def thrust_min_N(self) -> float:
        """Smallest thrust the engine can hold while running."""
        return self.throttle_min * self.thrust_max_N

    @property
    def exhaust_speed_mps(self) -> float:
        """Effective exhaust speed Isp * g0."""
        return self.isp_s * self.g0_mps2

    @property
    def mdot_per_N(self) -> float:
        """Propellant mass flow per newton of thrust [kg/s/N]."""
        return 1.0 / self.exhaust_speed_mps

    @property
    def max_tilt_rad(self) -> float:
        """Thrust pointing cone half-angle [rad]."""
        return math.radians(self.max_tilt_deg)

    @property
    def glide_slope_rad(self) -> float:
        """Glide-slope angle above the horizon [rad]."""
        return math.radians(self.glide_slope_deg)
