"""World assembly: an imported DEM becomes a MuJoCo world that renders and carries rocks."""

import numpy as np

from sim.scenario import load_scenario
from sim.world.build import build
from sim.world.camera import Camera
from sim.world.physics import Physics


def test_world_from_an_imported_dem(tmp_path):
    y, x = np.mgrid[0:800, 0:800].astype(float)
    z = 3.0 * np.sin(x / 40.0) * np.cos(y / 55.0) + 0.01 * x
    np.save(tmp_path / "dem.npy", z, allow_pickle=False)
    (tmp_path / "s.yaml").write_text(
        "terrain:\n  source: dem\n  extent_m: 700\n  fine_extent_m: 100\n"
        "  dem: {path: dem.npy, posting_m: 1.0, ils_pixel: [400, 400], add_rocks: true}\n"
        "  rocks: {abundance_k: 0.05}\n"
        "camera: {width_px: 320, height_px: 240}\n"
    )
    spec = load_scenario(tmp_path / "s.yaml")
    built = build(spec)
    t = built.terrain
    assert float(t.elevation(0.0, 0.0)) == 0.0
    # The DEM's shape survives: +x runs along the DEM's columns from the ILS pixel.
    dz = float(t.bare.sample(20.0, 0.0)) - float(t.bare.sample(0.0, 0.0))
    assert abs(dz - (z[400, 420] - z[400, 400])) < 0.1
    assert len(t.rocks) > 100  # procedural rocks added on the DEM
    cam = Camera(built.world)
    frame = cam.render(Physics(built.world).data, 0.0)
    cam.close()
    assert frame.rgb.std() > 5 and np.isfinite(frame.depth_m).all()
