"""Physics against analytic results: free fall, hover, propellant, landing on legs."""

import math

import numpy as np
import pytest

from sim.world.build import build
from sim.world.physics import G0_MPS2, Physics
from tests.sim.conftest import small_spec

G_MOON = 1.62


def _physics(*overrides):
    return Physics(build(small_spec(*overrides)).world)


def test_free_fall_matches_analytic_within_1cm():
    p = _physics("approach.position_m=[0,0,300]", "approach.velocity_mps=[0,0,0]")
    z0 = p.r_W[2]
    worst = 0.0
    while p.time_s < 5.0 - 1e-9:
        p.step(0.0, np.zeros(3))
        worst = max(worst, abs(p.r_W[2] - (z0 - 0.5 * G_MOON * p.time_s**2)))
    assert p.time_s == pytest.approx(5.0)
    assert worst < 0.01


def test_thrust_equal_to_weight_holds_altitude():
    p = _physics("approach.position_m=[0,0,300]", "approach.velocity_mps=[0,0,0]")
    z0 = p.r_W[2]
    while p.time_s < 10.0 - 1e-9:
        p.step(p.mass_kg * G_MOON, np.zeros(3))
    assert abs(p.r_W[2] - z0) < 0.1
    assert p.propellant_used_kg > 0


def test_propellant_is_the_integral_of_thrust_over_isp_g0():
    p = _physics("approach.position_m=[0,0,300]", "approach.velocity_mps=[0,0,0]")
    m0 = p.mass_kg
    expected = 0.0
    dt = p.model.opt.timestep
    for thrust_N, n in ((3000.0, 1500), (2000.0, 1000), (4500.0, 500)):
        for _ in range(n // 10):
            p.step(thrust_N, np.zeros(3), n_steps=10)
        expected += thrust_N * n * dt / (p.isp_s * G0_MPS2)
    assert p.propellant_used_kg == pytest.approx(expected, rel=1e-3)
    assert m0 - p.mass_kg == pytest.approx(expected, rel=1e-3)


def test_throttle_range_is_enforced():
    p = _physics("approach.position_m=[0,0,300]")
    p.step(100.0, np.zeros(3))  # below half the minimum: engine off
    assert p.thrust_N == 0.0
    p.step(1000.0, np.zeros(3))  # below the minimum: minimum
    assert p.thrust_N == pytest.approx(0.3 * 4500.0)
    p.step(9000.0, np.zeros(3))
    assert p.thrust_N == pytest.approx(4500.0)


def _drop(*overrides, settle_s=4.0):
    p = _physics("approach.velocity_mps=[0,0,0]", *overrides)
    while p.time_s < settle_s:
        p.step(0.0, np.zeros(3))
    return p


def test_lander_dropped_upright_on_flat_ground_stands():
    p = _drop("approach.position_m=[0,0,1.6]")
    c = p.contacts()
    assert p.tilt_deg < 2.0
    assert c.pads_touching == (0, 1, 2, 3) and not c.other_parts


def test_lander_with_a_leg_on_a_1m_rock_tips_or_tilts():
    # Pad 0 is at 45 deg, 2 m out: put a 1 m high rock under it.
    x, y = 2.0 * math.cos(math.pi / 4), 2.0 * math.sin(math.pi / 4)
    p = _drop(
        "approach.position_m=[0,0,2.6]",
        f"terrain.placed_rocks=[{{x_m: {x}, y_m: {y}, diameter_m: 1.2, height_m: 1.0}}]",
    )
    assert p.tilt_deg > 10.0
    assert p.contacts().rocks_touched


def _fly_down(p, log_full_every=7):
    """Descend from 30 m onto rocky ground with a varying command, contacts only below
    5 m (as the loop does); the lander's state at every control step and, now and then,
    what the full world shows (its pads, the camera's frame: what renders would see)."""
    rng = np.random.default_rng(3)
    trace, contacts = [], 0
    for k in range(1500):
        p.enable_contacts(p.r_W[2] < 5.0)
        trace += [*p.r_W, *p.R_WB.ravel()]  # read right after a switch, before a step
        thrust = p.mass_kg * G_MOON * rng.uniform(0.5, 1.0)
        p.step(thrust, rng.uniform(-30, 30, 3), n_steps=int(rng.integers(1, 11)))
        trace += [p.time_s, *p.r_W, *p.v_W, *p.q_WB, *p.omega_B, p.mass_kg]
        if k % log_full_every == 0:
            d = p.data
            trace += [*p.pad_positions_W().ravel(), *d.cam_xpos.ravel(), d.ncon]
            contacts += d.ncon
    return np.array(trace), contacts


def test_flight_model_flies_the_full_world_bit_for_bit():
    import dataclasses

    world = build(
        small_spec(
            "approach.position_m=[0,0,30]",
            "approach.velocity_mps=[1,0,-2]",
            "terrain.rocks.abundance_k=0.1",
            "terrain.rocks.geom_min_diameter_m=0.3",
        )
    ).world
    assert world.flight_model is not None and world.flight_model.ngeom < 20 < world.model.ngeom
    fast, _ = _fly_down(Physics(world))
    full_only, contacts = _fly_down(Physics(dataclasses.replace(world, flight_model=None)))
    assert fast.shape == full_only.shape
    assert np.array_equal(fast, full_only)
    assert contacts > 0  # it did land: the contact phase is in the comparison
