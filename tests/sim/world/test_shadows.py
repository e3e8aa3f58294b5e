"""Cast shadows (sim.world.shadows) against a brute-force ray cast written here.

The reference marches every node's ray towards the sun in steps of posting / 32
(posting / 128 for the 60 deg sun, whose march is short and shadows small),
sampling the bilinear surface (the surface sim.world.shadows defines between nodes), until the
ray leaves the grid or climbs above the highest node; a node is shadowed when a sample
rises above its ray by more than the module's tolerance (1 mm). (The reference itself
steps over a ridge by up to (slope - tan e) x step / 2: at posting / 8 a few mm, and
about 1 cm at posting / 32 at the foot of a 1 m block, which on a 60 deg sun's small
shadows alone costs a few per cent of IoU.)
"""

import math

import numpy as np
import pytest
from scipy import ndimage

from sim.world import shadows

TOL_M = 1e-3
POSTING_M = 0.25
ELEVATIONS_DEG = (5.0, 8.0, 15.0, 30.0, 60.0)
AZIMUTHS_DEG = (0.0, 37.0, 90.0, 135.0, 210.0, 300.0)


def brute_force_shadow_mask(z, posting_m, elev_deg, az_deg, substeps=32):
    """Per-node ray march on the bilinear surface (plain numpy)."""
    ny, nx = z.shape
    ux, uy = math.cos(math.radians(az_deg)), math.sin(math.radians(az_deg))
    tan_e = math.tan(math.radians(elev_deg))
    z_max = z.max()
    ii, jj = np.divmod(np.arange(z.size), nx)
    z0 = z.ravel().copy()
    active = np.arange(z.size)
    shadowed = np.zeros(z.size, bool)
    k = 0
    while active.size:
        k += 1
        t = k / substeps  # along the ray, in postings
        x, y = jj[active] + t * ux, ii[active] + t * uy
        ray = z0[active] + t * posting_m * tan_e
        inside = (x >= -1e-9) & (x <= nx - 1 + 1e-9) & (y >= -1e-9) & (y <= ny - 1 + 1e-9)
        xc, yc = np.clip(x, 0, nx - 1), np.clip(y, 0, ny - 1)
        j0 = np.minimum(np.floor(xc).astype(int), nx - 2)
        i0 = np.minimum(np.floor(yc).astype(int), ny - 2)
        fx, fy = xc - j0, yc - i0
        s = (
            z[i0, j0] * (1 - fx) * (1 - fy)
            + z[i0, j0 + 1] * fx * (1 - fy)
            + z[i0 + 1, j0] * (1 - fx) * fy
            + z[i0 + 1, j0 + 1] * fx * fy
        )
        hit = inside & (s - ray > TOL_M)
        shadowed[active[hit]] = True
        active = active[inside & ~hit & (ray <= z_max + TOL_M)]
    return shadowed.reshape(ny, nx)


def rough_terrain(n, seed, posting_m=POSTING_M):
    """Gently rolling ground, 3 cm roughness, and sharp features: blocks one to three
    cells wide, a wall about one cell wide, cones and round bumps (positions in metres
    about the grid's centre, so odd and even grids carry the same features)."""
    rng = np.random.default_rng(seed)
    c = (n - 1) / 2 * posting_m
    x, y = np.meshgrid(np.arange(n) * posting_m - c, np.arange(n) * posting_m - c)
    z = ndimage.gaussian_filter(rng.standard_normal((n, n)), 6.0)
    z *= 0.4 / z.std()
    z += 0.03 * rng.standard_normal((n, n))
    half = 0.45 * n * posting_m
    for _ in range(12):  # blocks
        x0, y0 = rng.uniform(-half, half, 2)
        wx, wy = rng.uniform(0.12, 0.4), rng.uniform(0.12, 1.5)  # half-widths
        z += rng.uniform(0.3, 1.5) * ((np.abs(x - x0) < wx) & (np.abs(y - y0) < wy))
    th = rng.uniform(0, np.pi)  # a thin wall, 0.5 m high
    d = (x - rng.uniform(-5, 5)) * math.sin(th) - (y - rng.uniform(-5, 5)) * math.cos(th)
    along = x * math.cos(th) + y * math.sin(th)
    z += 0.5 * ((np.abs(d) < 0.15) & (np.abs(along) < 0.3 * n * posting_m))
    for _ in range(6):  # cones and bumps
        x0, y0 = rng.uniform(-half, half, 2)
        r = np.hypot(x - x0, y - y0)
        h, rad = rng.uniform(0.4, 1.5), rng.uniform(0.4, 1.5)
        bump = np.clip(1 - r / rad, 0, None) if rng.random() < 0.5 else np.exp(-((r / rad) ** 2))
        z += h * bump
    return z


def iou(a, b):
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def check(z, elev, az, posting_m=POSTING_M):
    ref = brute_force_shadow_mask(z, posting_m, elev, az, substeps=32 if elev < 45 else 128)
    got = shadows.shadow_mask(z, posting_m, elev, az)
    assert got.shape == z.shape and got.dtype == bool
    assert ref.sum() > 50, "the terrain should cast some shadow"
    score = iou(got, ref)
    area_err = abs(int(got.sum()) - int(ref.sum())) / ref.sum()
    assert score >= 0.98 and area_err <= 0.02, (
        f"{z.shape} elev {elev} az {az}: IoU {score:.4f}, area {got.mean():.4f} vs {ref.mean():.4f}"
    )


@pytest.fixture(scope="module", params=[121, 120])
def terrain(request):
    return rough_terrain(request.param, seed=request.param)


@pytest.mark.parametrize("elev", ELEVATIONS_DEG)
@pytest.mark.parametrize("az", AZIMUTHS_DEG)
def test_matches_brute_force_ray_cast(terrain, elev, az):
    check(terrain, elev, az)


@pytest.mark.parametrize(("elev", "az"), [(5.0, 37.0), (8.0, 300.0), (30.0, 90.0), (60.0, 210.0)])
def test_matches_brute_force_on_a_larger_odd_grid(elev, az):
    check(rough_terrain(241, seed=7), elev, az)


@pytest.mark.parametrize("az", [0.0, 37.0])
def test_thin_wall_shadows_alike_on_odd_and_even_grids(az):
    # The former rotate-sweep-rotate lost most of an oblique wall's shadow (8 % of the
    # grid instead of 28 % here at 37 deg).
    area = {}
    for n in (241, 240):
        rng = np.random.default_rng(3)
        z = 0.03 * rng.standard_normal((n, n))
        x = (np.arange(n) - (n - 1) / 2) * POSTING_M
        gx, gy = np.meshgrid(x, x)
        a = math.radians(az)
        along_sun = gx * math.cos(a) + gy * math.sin(a)
        z[np.abs(along_sun - 10.0) < 0.2] += 0.5  # a 0.5 m wall, 0.4 m thick, facing the sun
        mask = shadows.shadow_mask(z, POSTING_M, 8.0, az)
        ref = brute_force_shadow_mask(z, POSTING_M, 8.0, az)
        assert iou(mask, ref) >= 0.98
        area[n] = mask.mean()
    assert area[241] == pytest.approx(area[240], rel=0.03)
    assert area[241] > 0.2


def _rock_on_flat_ground(shape, h_m, radius_m, posting_m, reach_m):
    half = int(math.ceil(reach_m / posting_m)) + 3
    offs = np.arange(-half, half + 1) * posting_m  # the rock's centre on a node
    x, y = np.meshgrid(offs, offs)
    rho = np.hypot(x, y) / radius_m
    if shape == "cone":
        z = h_m * np.clip(1 - rho, 0, None)
    else:  # a half-ellipsoid cap, as sim.world.rocks' rocks
        z = h_m * np.sqrt(np.clip(1 - rho**2, 0, None))
    return x, y, z


@pytest.mark.parametrize("elev", ELEVATIONS_DEG)
@pytest.mark.parametrize(
    ("shape", "az"),
    [("cone", 0.0), ("cone", 90.0), ("cone", 225.0), ("cap", 37.0), ("cap", 180.0), ("cap", 300.0)],
)
def test_rock_shadow_length_on_flat_ground(shape, az, elev):
    """Shadow length: the farthest shadowed node along the anti-sun direction, from the
    rock's centre. A cone's apex casts the tip at h / tan(e); a half-ellipsoid's tip is
    where the grazing ray tangent to it lands, sqrt(R^2 + (h / tan e)^2). The cone is
    tested along grid lines and the diagonal, where nodes lie on the shadow's axis (its
    shadow ends in a sharp wedge that nodes off the axis miss); the cap's tip is round."""
    h, radius = 1.0, 0.25
    want = h / math.tan(math.radians(elev))
    if shape == "cap":
        want = math.hypot(radius, want)
    posting = min(radius / 10, want / 60)
    x, y, z = _rock_on_flat_ground(shape, h, radius, posting, want + radius)
    mask = shadows.shadow_mask(z, posting, elev, az)
    a = math.radians(az)
    back = -(x * math.cos(a) + y * math.sin(a))
    assert back[mask].max() == pytest.approx(want, rel=0.05)
    assert np.all(back[mask] > -radius)  # nothing on the sun's side of the rock
    r = np.hypot(x, y)
    outside = mask & (r > radius)
    across = np.abs(-x * math.sin(a) + y * math.cos(a))
    assert np.all(across[outside] <= radius + posting)  # within the rock's width


def test_flat_ground_and_slopes_facing_the_sun_are_lit():
    z = np.zeros((50, 51))
    assert not shadows.shadow_mask(z, 0.5, 5.0, 30.0).any()
    ramp = np.tile(np.arange(51) * 0.5 * math.tan(math.radians(20.0)), (50, 1))  # rises to +x
    assert not shadows.shadow_mask(ramp, 0.5, 5.0, 180.0).any()  # faces the sun (-x): lit
    # Sun in +x, 5 deg up: the 20 deg slope faces away, every node but the last column
    # (whose ray leaves the grid at once) is in the slope's own shadow.
    mask = shadows.shadow_mask(ramp, 0.5, 5.0, 0.0)
    assert mask[:, :-1].all() and not mask[:, -1].any()


def test_rejects_a_sun_below_the_horizon():
    with pytest.raises(ValueError):
        shadows.shadow_mask(np.zeros((4, 4)), 1.0, 0.0, 0.0)
