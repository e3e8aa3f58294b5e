"""The terrain section: procedural craters and rocks, placed ones, a hazard zone, a DEM."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from sim.scenario.fields import NonNegFloat, PosFloat, StrictSpec


class CraterSpec(StrictSpec):
    """Crater size-frequency distribution N(>D) = a_per_km2 * D^-b per km^2 (D in m).

    The default is the VIPER environmental specification, valid for D <= 80 m.
    Procedural craters are drawn over the whole coarse extent; an imported DEM gets
    none (only its placed craters, which take the fresh shape ratios from here).
    """

    a_per_km2: NonNegFloat = Field(
        29174.0,
        title="SFD coefficient a",
        description="Coefficient a of the cumulative size-frequency distribution "
        "N(>D) = density_scale * a * D^-b: craters per km^2 wider than D, with D in metres.",
    )
    b: PosFloat = Field(
        1.92,
        title="SFD exponent b",
        description="Exponent b of N(>D) = density_scale * a * D^-b (dimensionless).",
    )
    density_scale: NonNegFloat = Field(
        1.0,
        title="Crater density scale",
        description="Multiplies the size-frequency distribution (dimensionless; 1 = VIPER, "
        "0 = no procedural craters).",
    )
    d_min_m: PosFloat = Field(
        2.0, title="Smallest crater diameter", description="Smallest procedural crater, m."
    )
    d_max_m: PosFloat = Field(
        80.0,
        title="Largest crater diameter",
        description="Largest procedural crater, m (above d_min_m; the VIPER SFD holds to 80 m).",
    )
    fresh_fraction: Annotated[float, Field(ge=0, le=1)] = Field(
        0.3,
        title="Fresh crater fraction",
        description="Fraction of procedural craters that are fresh (0 to 1); the others are "
        "degraded, with 20-70 % of the fresh depth and 0-50 % of the fresh rim (uniform).",
    )
    depth_ratio_fresh: PosFloat = Field(
        0.196,
        title="Fresh depth / diameter",
        description="Depth from rim crest to floor over rim-crest diameter of fresh craters "
        "(Pike 1977; dimensionless); a placed degraded crater gets 0.45 of it.",
    )
    rim_ratio_fresh: NonNegFloat = Field(
        0.036,
        title="Fresh rim height / diameter",
        description="Rim crest height above the surroundings over diameter of fresh craters "
        "(dimensionless); a placed degraded crater gets 0.25 of it.",
    )

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class RockSpec(StrictSpec):
    """Golombek-Rapp rocks: cumulative fractional area F(D) = k exp(-q D), q = 1.79 + 0.152/k.

    Procedural rocks exist only inside the fine heightfield. Each rock is a
    half-ellipsoid (semi-axes D/2, D/2 and its height) on the bare surface at its centre.
    """

    abundance_k: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.05,
        title="Rock abundance k",
        description="Golombek-Rapp abundance k: the fractional area covered by rocks of all "
        "sizes, F(D) = k exp(-q D) with q = 1.79 + 0.152 / k and D in m (dimensionless, 0 to "
        "0.5; 0 = no procedural rocks). Outside a hazard zone, which has its own.",
    )
    d_min_m: PosFloat = Field(
        0.1, title="Smallest rock diameter", description="Smallest procedural rock, m."
    )
    d_max_m: PosFloat = Field(
        3.0,
        title="Largest rock diameter",
        description="Largest procedural rock, m (above d_min_m).",
    )
    height_ratio: Annotated[float, Field(gt=0, le=1)] = Field(
        0.5,
        title="Rock height / diameter",
        description="Exposed height over diameter of procedural rocks and of placed rocks "
        "without height_m (dimensionless, in (0, 1]).",
    )
    geom_min_diameter_m: PosFloat = Field(
        0.5,
        title="Smallest geom rock",
        description="Rocks at least this wide (m) are MuJoCo collision geoms (at most 3000: "
        "placed rocks first, then the largest); smaller ones are stamped into the fine "
        "heightfield.",
    )
    ejecta_factor: NonNegFloat = Field(
        3.0,
        title="Ejecta rock factor",
        description="Rock density multiplier on fresh craters' ejecta, the ring 1 to 2 crater "
        "radii from the centre (dimensionless; 1 or less = no extra rocks).",
    )

    @model_validator(mode="after")
    def _check_range(self):
        if self.d_min_m >= self.d_max_m:
            raise ValueError("d_min_m must be below d_max_m")
        return self


class PlacedRock(StrictSpec):
    """A rock put at a given place, e.g. one at the ILS for a forced-hazard test.

    Placed rocks are kept whatever ``clear_radius_m`` and ``source`` say.
    """

    x_m: float = Field(title="Rock x", description="x of the rock's centre in W, m.")
    y_m: float = Field(title="Rock y", description="y of the rock's centre in W, m.")
    diameter_m: PosFloat = Field(title="Rock diameter", description="Rock diameter, m.")
    height_m: PosFloat | None = Field(
        None,
        title="Rock height",
        description="Exposed height above the bare surface at its centre, m; null = "
        "terrain.rocks.height_ratio x diameter_m.",
    )


class PlacedCrater(StrictSpec):
    """A crater put at a given place (fresh shape unless ``fresh`` is false).

    Placed craters are kept whatever ``clear_radius_m`` and ``source`` say.
    """

    x_m: float = Field(title="Crater x", description="x of the crater's centre in W, m.")
    y_m: float = Field(title="Crater y", description="y of the crater's centre in W, m.")
    diameter_m: PosFloat = Field(
        title="Crater diameter", description="Rim-crest diameter of the crater, m."
    )
    fresh: bool = Field(
        True,
        title="Fresh crater",
        description="true: the fresh shape (terrain.craters depth_ratio_fresh and "
        "rim_ratio_fresh); false: degraded, with 0.45 of the fresh depth and 0.25 of the "
        "fresh rim.",
    )


class HazardZone(StrictSpec):
    """A disk with its own rock abundance and crater density (e.g. a rock field at the ILS)."""

    centre_m: tuple[float, float] = Field(
        (0.0, 0.0), title="Zone centre", description="(x, y) of the zone's centre in W, m."
    )
    radius_m: PosFloat = Field(40.0, title="Zone radius", description="Radius of the zone, m.")
    rock_abundance_k: Annotated[float, Field(ge=0, le=0.5)] = Field(
        0.15,
        title="Zone rock abundance k",
        description="Golombek-Rapp rock abundance k inside the zone, replacing "
        "terrain.rocks.abundance_k there (dimensionless, 0 to 0.5).",
    )
    crater_density_scale: NonNegFloat = Field(
        3.0,
        title="Zone crater density scale",
        description="Crater SFD multiplier inside the zone (dimensionless): when above "
        "terrain.craters.density_scale, extra procedural craters centred in the zone raise "
        "its density to this; when below, the zone has the background's craters.",
    )


class DemSpec(StrictSpec):
    """An imported DEM: any raster GDAL reads (GeoTIFF of any compression, PDS3 IMG, PDS4,
    ISIS2/3 cube, VICAR, ...) or a .npy array (`sim.world.dem`).

    A georeferenced raster needs a projected CRS in metres, north up with square pixels;
    its posting and map coordinates come from its transform, its GDAL scale and offset
    are applied (height = raw * scale + offset) and its nodata cells are holes. A raster
    without a CRS and a .npy are plain images whose posting is posting_m. Row 0 is the
    north edge (+y in W), columns run along +x (east); the heights (metres) are shifted
    so that the surface at the ILS is z = 0. The DEM must cover the fine heightfield
    (fine_extent_m) around the ILS; beyond its edge the coarse field repeats the edge
    heights. Holes are filled from the nearest valid cell for rendering and physics and
    marked unknown on the fine grid (Terrain.unknown_fine).
    """

    path: str = Field(
        title="DEM file",
        description="A raster GDAL reads (GeoTIFF/COG, PDS3 .img/.lbl, PDS4 .xml, ISIS .cub, "
        "VICAR, ENVI, EHdr, AAIGrid, HFA) or a .npy, of heights in metres after the file's "
        "scale and offset; a relative path is relative to the scenario file's folder (to the "
        "working directory when given with --set).",
    )
    posting_m: PosFloat | None = Field(
        None,
        title="DEM posting",
        description="Metres per pixel; required for a .npy and for a raster without a CRS; "
        "for a georeferenced raster null (its transform gives it) or equal to its posting.",
    )
    ils_pixel: tuple[int, int] | None = Field(
        None,
        title="ILS pixel",
        description="(row, col) of the ILS pixel in the file, row 0 at the top (north) edge; "
        "its centre becomes W's origin. At most one of ils_pixel and ils_map_m; both null = "
        "the centre pixel (rows // 2, cols // 2).",
    )
    ils_map_m: tuple[float, float] | None = Field(
        None,
        title="ILS map position",
        description="(easting, northing) of the ILS in the raster's projected CRS, m; it "
        "becomes W's origin. Georeferenced rasters only; at most one of ils_pixel and "
        "ils_map_m.",
    )
    add_rocks: bool = Field(
        True,
        title="Add procedural rocks",
        description="Add procedural rocks (terrain.rocks, and a zone's abundance) on the "
        "DEM's fine heightfield.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.ils_pixel is not None and self.ils_map_m is not None:
            raise ValueError("give ils_pixel or ils_map_m, not both")
        return self


class TerrainSpec(StrictSpec):
    """The terrain: procedural (fBm relief, craters, rocks) or an imported DEM.

    Two nested square heightfields centred on the ILS: a fine one of ``fine_extent_m`` at
    ``fine_posting_m`` (procedural rocks, cast shadows and truth labels live there) and a
    coarse one of ``extent_m`` at ``coarse_posting_m`` around it.
    """

    source: Literal["procedural", "dem"] = Field(
        "procedural",
        title="Terrain source",
        description="'procedural': fractal relief, procedural craters and rocks; 'dem': "
        "heights from the file in dem (no fractal relief or procedural craters; procedural "
        "rocks when dem.add_rocks).",
    )
    extent_m: PosFloat = Field(
        1200.0,
        title="Coarse extent",
        description="Side of the coarse square heightfield centred on the ILS, m (a whole "
        "number of coarse postings, an odd number of nodes).",
    )
    coarse_posting_m: PosFloat = Field(
        4.0, title="Coarse posting", description="Node spacing of the coarse heightfield, m."
    )
    fine_extent_m: PosFloat = Field(
        240.0,
        title="Fine extent",
        description="Side of the fine square heightfield centred on the ILS, m (at most "
        "extent_m); procedural rocks, cast shadows and the truth labels' hazards exist "
        "only inside it.",
    )
    fine_posting_m: Annotated[float, Field(gt=0, le=1.0)] = Field(
        0.25,
        title="Fine posting",
        description="Node spacing of the fine heightfield, m (at most 1).",
    )
    rms_slope_deg: Annotated[float, Field(ge=0, lt=45)] = Field(
        4.0,
        title="RMS slope",
        description="RMS slope of the fractal relief at a 1 m baseline (RMS height "
        "difference at 1 m lag, over the lag, along x or y), deg; procedural terrain only.",
    )
    hurst: Annotated[float, Field(gt=0, lt=1)] = Field(
        0.8,
        title="Hurst exponent",
        description="Hurst exponent H of the fractal (fBm) relief, in (0, 1): power spectrum "
        "~ k^-(2 + 2H); the amplitude comes from rms_slope_deg. Procedural terrain only.",
    )
    craters: CraterSpec = Field(
        CraterSpec(),
        title="Craters",
        description="Procedural crater population and the fresh crater shape.",
    )
    rocks: RockSpec = Field(
        RockSpec(),
        title="Rocks",
        description="Procedural rocks inside the fine heightfield; height_ratio and "
        "geom_min_diameter_m apply to placed rocks too.",
    )
    placed_rocks: tuple[PlacedRock, ...] = Field(
        (),
        max_length=10_000,
        title="Placed rocks",
        description="Rocks at given places, added to the others (at most 10000).",
    )
    placed_craters: tuple[PlacedCrater, ...] = Field(
        (),
        max_length=10_000,
        title="Placed craters",
        description="Craters at given places, added to the others (at most 10000).",
    )
    clear_radius_m: NonNegFloat = Field(
        0.0,
        title="Clear radius",
        description="Procedural rocks whose disc, and procedural craters whose disc of 1.5 "
        "crater radii, would reach within this distance of the ILS are left out, m; 0 = "
        "none.",
    )
    zone: HazardZone | None = Field(
        None,
        title="Hazard zone",
        description="A disc with its own rock abundance and crater density; null = none.",
    )
    dem: DemSpec | None = Field(
        None,
        title="Imported DEM",
        description="The DEM file; required when source is 'dem', unused otherwise.",
    )

    @model_validator(mode="after")
    def _check(self):
        if self.fine_extent_m > self.extent_m:
            raise ValueError("fine_extent_m must not exceed extent_m")
        if self.source == "dem" and self.dem is None:
            raise ValueError("source 'dem' needs a 'dem' section")
        return self
