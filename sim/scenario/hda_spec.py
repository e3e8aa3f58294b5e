"""The ``hda`` section: which site selector flies, the imaging window, and every setting
of the HDA pipeline (`hda.config.HdaConfig`, whose defaults are this section's).

The selector, detector and site finder are names looked up in their registries
(`sim.selectors.SELECTORS`, `hda.detectors.DETECTORS`, `hda.sites.SITE_FINDERS`):
a scenario may name any registered method, and the schema lists them.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field

from hda.config import LONG_SIDE_RANGE_PX, HdaConfig
from hda.registry import Registry
from sim.scenario.fields import NonNegFloat, PosFloat, StrictSpec


def method_registry(kind: str) -> Registry:
    """The registry of one kind of method: 'selector', 'detector' or 'site finder'.

    Imported on first use, not with this module: the selectors' module imports the
    scenario package.
    """
    if kind == "selector":
        from sim.selectors import SELECTORS

        return SELECTORS
    if kind == "detector":
        from hda.detectors import DETECTORS

        return DETECTORS
    if kind == "site finder":
        from hda.sites import SITE_FINDERS

        return SITE_FINDERS
    raise ValueError(f"no registry of {kind!r}")


def _method_name(kind: str) -> Any:
    """A str that must name a registered method of ``kind``; the schema lists the names
    registered when it is made."""

    def check(name: str) -> str:
        method_registry(kind).lookup(name)  # ValueError naming the registered ones
        return name

    def enum(schema: dict) -> None:
        schema["enum"] = list(method_registry(kind).names())

    return Annotated[str, AfterValidator(check), Field(json_schema_extra=enum)]


SelectorName = _method_name("selector")
DetectorName = _method_name("detector")
SiteFinderName = _method_name("site finder")
Percentile = Annotated[float, Field(ge=0, le=100)]

# Keys of this section that name an HdaConfig field differently (the scenario's came first).
_CONFIG_NAMES = {
    "max_hazard_height_m": "max_roughness_m",
    "sfm_features": "n_orb_features",
    "model_path": "network_model",
}
# Keys of this section that are the harness's, not the pipeline's.
_HARNESS_KEYS = ("selector", "imaging_window_s", "n_frames", "latency_s", "budget_s")


class HdaSpec(StrictSpec):
    """Site selection: which selector, the imaging window, and the HDA pipeline's settings.

    Frames are taken in the imaging window from t = 0; when it closes the selector runs,
    and its site is handed to guidance after the selection latency. The pipeline's
    settings are `hda.config.HdaConfig`'s, with its defaults (`pipeline_config`).
    """

    selector: SelectorName = Field(
        "ils",
        title="Site selector",
        description="A registered selector: 'ils': land blind at the ILS; 'oracle': the "
        "truly safe site nearest the ILS that guidance can reach (from the truth: the upper "
        "bound); 'perfect_perception': the HDA pipeline on the frames' truth labels, whatever "
        "the detector (the perfect-perception baseline); 'hda': the HDA pipeline on the "
        "imaging window's frames with the detector below.",
    )
    detector: DetectorName = Field(
        HdaConfig.detector,
        title="Hazard detector",
        description="A registered detector, of the 'hda' selector: 'network' (the paper's "
        "hazard network, ONNX: the shipped scenarios fly it), 'labels' (the truth label "
        "image: the perfect-perception baseline, as the 'perfect_perception' selector) or "
        "'classical' (image processing).",
    )
    site_finder: SiteFinderName = Field(
        HdaConfig.site_finder,
        title="Site finder",
        description="A registered site finder: how the 'hda' selector finds hazard-free "
        "regions in the mask: 'distance' (distance transform), 'quadtree' (the paper's: a "
        "whole aligned quadrant must be free) or 'quadtree_regions' (the paper's free "
        "leaves merged into regions before the VFDE check).",
    )
    imaging_window_s: PosFloat = Field(
        5.0,
        title="Imaging window",
        description="Length of the imaging window from t = 0, s: the lander holds its "
        "approach while n_frames frames are taken evenly over it; the selector runs when it "
        "closes.",
    )
    n_frames: Annotated[int, Field(ge=1, le=50)] = Field(
        3,
        title="Frames",
        description="Frames in the imaging window (1 to 50), the first at t = 0 and the last "
        "at imaging_window_s; the 'hda' selector needs at least 2.",
    )
    latency_s: NonNegFloat | None = Field(
        None,
        title="Selection latency",
        description="Simulated selection latency, s: the site is applied this long after the "
        "window closes, the lander flying on towards the ILS meanwhile; null = the "
        "selector's measured wall time (machine-dependent).",
    )
    budget_s: PosFloat = Field(
        10.0,
        title="HDA budget",
        description="HDA time budget, s (the paper's 10 s): a selection whose latency is "
        "longer is discarded and the lander keeps the ILS.",
    )
    vfde_m: PosFloat = Field(
        HdaConfig.vfde_m,
        title="VFDE diameter",
        description="Vehicle footprint plus GNC dispersion: the smallest safe diameter, m. "
        "The 'hda' sites must hold it; the oracle and the judge's truly-safe check use a "
        "disc of this diameter.",
    )
    safety_margin_m: NonNegFloat = Field(
        HdaConfig.safety_margin_m,
        title="Safety margin",
        description="Clearance around detected hazards, m: the 'hda' hazard mask is dilated "
        "by it (converted to pixels at the image centre).",
    )
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        HdaConfig.max_slope_deg,
        title="Slope tolerance",
        description="Largest slope of a site's fitted plane for the 'hda' selector, deg; the "
        "oracle uses the smaller of this and success.max_slope_deg.",
    )
    max_hazard_height_m: PosFloat = Field(
        HdaConfig.max_roughness_m,
        title="Roughness tolerance",
        description="Roughness tolerance of the 'hda' selector, m: the residual "
        "(roughness_measure) of a site's 3D points about its plane (the paper's hazard "
        "height); the oracle's relief limit is the smaller of this and "
        "success.max_hazard_height_m.",
    )
    max_sites: Annotated[int, Field(ge=1)] = Field(
        HdaConfig.max_sites,
        title="Most sites",
        description="Most ranked sites the 'hda' selector returns; rank 1 is flown.",
    )
    sfm_features: Annotated[int, Field(ge=100, le=50000)] = Field(
        HdaConfig.n_orb_features,
        title="SfM features",
        description="Most ORB keypoints the 'hda' structure from motion takes in the "
        "reference frame (ref_frame), inside the candidate sites, spread over the orb_grid "
        "of the image (more: better slopes, slower).",
    )
    model_path: str | None = Field(
        HdaConfig.network_model,
        title="Network model",
        description="ONNX model of detector 'network'; a relative path is relative to the "
        "scenario file's folder (to the working directory when given with --set); null = "
        "the shipped hda/models/hazard_mnv2.onnx.",
    )
    network_safe_bias: float | None = Field(
        HdaConfig.network_safe_bias,
        ge=-10.0,
        le=10.0,
        title="Network safe bias",
        description="Network operating point, in logits: subtracted from the safe logit "
        "before the argmax (larger: fewer, surer safe pixels); null = the model's "
        "calibrated one.",
    )
    network_full_resolution: bool = Field(
        HdaConfig.network_full_resolution,
        title="Network at full resolution",
        description="Run the network on the full frame instead of resized to the long side "
        "it was trained at (1024 px for the shipped model); slower.",
    )
    network_precision: Literal["float", "int8"] = Field(
        HdaConfig.network_precision,
        title="Network precision",
        description="'int8' (the default): the static INT8 quantization "
        "hda/models/hazard_mnv2_int8.onnx of the shipped network (every figure of its card "
        "within a point of float, at 0.75 to 0.8 of the time: hda/models/MODEL_CARD_int8.md); "
        "'float': hda/models/hazard_mnv2.onnx. It picks the packaged model: with model_path "
        "set, that file runs at its own precision (its metadata) and this key is not used.",
    )
    network_flips: Literal[1, 2, 4] = Field(
        HdaConfig.network_flips,
        title="Network test-time flips",
        description="Views of the frame the network runs on: 1 (the frame), 2 (and its "
        "left-right mirror) or 4 (and its two other mirrors); their logits, flipped back, "
        "are averaged. Each view is a network run.",
    )
    network_long_side_px: int | None = Field(
        HdaConfig.network_long_side_px,
        ge=LONG_SIDE_RANGE_PX[0],
        le=LONG_SIDE_RANGE_PX[1],
        title="Network input long side",
        description="The long side [px] the frame is resized to for the network; null = the "
        "model's own input policy (1024 px for the shipped model). Larger than the frame "
        "upsamples it: small rocks span more of the network's stride; slower.",
    )
    second_looks: list[Literal["shadow_verified", "least_bad"]] = Field(
        list(HdaConfig.second_looks),
        title="Second looks",
        description="What the HDA tries, in order, when its strict pass (the paper's: every "
        "hazard class, a whole VFDE) ranks no site: 'shadow_verified' (shadow is unknown "
        "ground, accepted where the structure from motion has points on it and the plane "
        "fit says flat and smooth), 'least_bad' (the same with regions down to "
        "least_bad_diameter_m and no safety margin: better than the un-vetted ILS). [] = the paper's strict configuration. The summary says "
        "which one found the site (hda.second_look).",
    )
    shadow_min_points: Annotated[int, Field(ge=1, le=1000)] = Field(
        HdaConfig.shadow_min_points,
        title="Points on a shadow",
        description="Second look 'shadow_verified': the fewest 3D points on a candidate's "
        "shadowed pixels when shadow covers more than shadow_max_unverified of it.",
    )
    shadow_max_unverified: Annotated[float, Field(ge=0, le=1)] = Field(
        HdaConfig.shadow_max_unverified,
        title="Unverified shadow share",
        description="Second look 'shadow_verified': share of a candidate that may be shadow "
        "without 3D points on it (0 to 1).",
    )
    least_bad_diameter_m: PosFloat = Field(
        HdaConfig.least_bad_diameter_m,
        title="Least-bad region diameter",
        description="Second look 'least_bad': the smallest region diameter accepted, m (at "
        "most vfde_m; the lander's footpads span about 4.6 m).",
    )
    shading_weight: Annotated[float, Field(ge=0)] = Field(
        HdaConfig.shading_weight,
        title="Shading term weight",
        description="Weight of the shading term in the site cost J: the spread of the "
        "ground's brightness inside the VFDE disc, low-passed by shading_blur_m (relief "
        "too gentle for the structure from motion still shades the ground under an oblique "
        "sun), over 0.3. 0 (the default) with dark_weight 0: the paper's J (area, slope, "
        "roughness); the shipped scenarios set 0.5 (README, 'Why top sites fail').",
    )
    shading_blur_m: PosFloat = Field(
        HdaConfig.shading_blur_m,
        title="Shading low-pass",
        description="Standard deviation of the low-pass of the shading term, on the ground, m.",
    )
    dark_weight: Annotated[float, Field(ge=0)] = Field(
        HdaConfig.dark_weight,
        title="Dark term weight",
        description="Weight of the dark term in the site cost J: the share of the VFDE "
        "disc's pixels darker than 0.6 of its median brightness (the small shadows of "
        "rocks and sharp relief the detector leaves out), over 0.05. 0 (the default) with "
        "shading_weight 0: the paper's J; the shipped scenarios set 0.5.",
    )
    relief_weight: Annotated[float, Field(ge=0)] = Field(
        HdaConfig.relief_weight,
        title="Relief term weight",
        description="Weight of the relief term in the site cost J: the relief network's "
        "probability (hda/models/site_relief.onnx) that the site's 10 m disc is not truly "
        "safe, seen in an ortho patch of the reference frame. 0 (the default): the paper's J.",
    )
    max_divert_m: PosFloat | None = Field(
        HdaConfig.max_divert_m,
        title="Divert range",
        description="Sites whose centre lies farther than this from the ILS, horizontally, "
        "are dropped, m. null: as far as the world has truth to judge a landing "
        "(terrain.fine_extent_m / 2 less the VFDE's radius: 115 m on the default terrain); "
        "a value beyond that is refused.",
    )
    roughness_measure: Literal["rms", "max"] = Field(
        HdaConfig.roughness_measure,
        title="Roughness measure",
        description="Which plane residual of a site's 3D points is held against "
        "max_hazard_height_m and enters the cost: 'rms' or 'max' (the largest; SfM points "
        "scatter about 0.2 m at 566 m range, so it measures the noise, not the ground).",
    )
    plane_fit: Literal["tls", "paper"] = Field(
        HdaConfig.plane_fit,
        title="Plane fit",
        description="The site's plane: 'tls' (total least squares) or 'paper' (the paper's "
        "least squares G p = 1, in coordinates shifted by paper_shift_m).",
    )
    paper_shift_m: PosFloat = Field(
        HdaConfig.paper_shift_m,
        title="Paper plane fit shift",
        description="Height of the coordinate origin above the points' centroid for plane_fit "
        "'paper' (its plane cannot pass through the origin), m.",
    )
    orb_grid: tuple[Annotated[int, Field(ge=1, le=64)], Annotated[int, Field(ge=1, le=64)]] = Field(
        HdaConfig.orb_grid,
        title="ORB grid",
        description="(columns, rows) of the image grid the ORB keypoints are spread over "
        "(1 to 64 each).",
    )
    orb_fast_threshold: Annotated[int, Field(ge=1, le=255)] = Field(
        HdaConfig.orb_fast_threshold,
        title="ORB FAST threshold",
        description="FAST corner threshold of ORB, grey levels (1 to 255; low: more corners "
        "on smooth regolith).",
    )
    sfm_matcher: Literal["guided", "guided_checked", "bf"] = Field(
        HdaConfig.sfm_matcher,
        title="SfM matcher",
        description="How reference features are found in the other frames: 'guided' tracks "
        "them through the homography of the known poses (fast, the default); "
        "'guided_checked' adds forward-backward and descriptor checks (the earlier default, "
        "twice the time, the same points on the shipped scenarios); 'bf' matches ORB "
        "descriptors brute force.",
    )
    ratio_test: Annotated[float, Field(gt=0, le=1)] = Field(
        HdaConfig.ratio_test,
        title="Ratio test",
        description="Lowe ratio between the two nearest Hamming neighbours a match must pass "
        "(dimensionless, in (0, 1]; sfm_matcher 'bf').",
    )
    max_hamming: Annotated[int, Field(ge=0, le=256)] = Field(
        HdaConfig.max_hamming,
        title="Largest descriptor distance",
        description="Matches whose ORB descriptors differ in more bits are dropped (0 to 256; "
        "sfm_matcher 'bf' and 'guided_checked').",
    )
    subpixel: bool = Field(
        HdaConfig.subpixel,
        title="Sub-pixel matches",
        description="Refine 'bf' matches with pyramidal Lucas-Kanade (ORB keypoints are "
        "whole pixels; depth from a short, forward-looking baseline needs sub-pixel accuracy).",
    )
    epipolar_px: PosFloat = Field(
        HdaConfig.epipolar_px,
        title="Epipolar tolerance",
        description="Largest distance of a match from its epipolar line (from the navigation "
        "poses), px.",
    )
    reproj_px: PosFloat = Field(
        HdaConfig.reproj_px,
        title="Reprojection tolerance",
        description="Largest reprojection error of a triangulated point in any view, px.",
    )
    min_parallax_deg: Annotated[float, Field(ge=0, lt=90)] = Field(
        HdaConfig.min_parallax_deg,
        title="Smallest parallax",
        description="Triangulated points whose rays meet at a smaller angle are dropped, deg.",
    )
    outlier_mad_k: NonNegFloat = Field(
        HdaConfig.outlier_mad_k,
        title="Plane fit outlier limit",
        description="A site's plane fit drops points further than this many robust sigmas "
        "(1.4826 x the median absolute residual, at least max_hazard_height_m) and refits "
        "once (dimensionless; 0 = off).",
    )
    max_candidates: Annotated[int, Field(ge=1, le=1000)] = Field(
        HdaConfig.max_candidates,
        title="Most candidates",
        description="Most candidate regions (largest first) passed to the 3D checks (1 to 1000).",
    )
    min_points_per_site: Annotated[int, Field(ge=3)] = Field(
        HdaConfig.min_points_per_site,
        title="Fewest points per site",
        description="Fewest 3D points inside a candidate for its plane fit (at least 3).",
    )
    quadtree_min_cell_px: Annotated[int, Field(ge=1)] = Field(
        HdaConfig.quadtree_min_cell_px,
        title="Smallest quadtree cell",
        description="Site finder 'quadtree': cells are not split below this side, px.",
    )
    quadtree_shifts: Annotated[int, Field(ge=1, le=16)] = Field(
        HdaConfig.quadtree_shifts,
        title="Quadtree grid shifts",
        description="Site finder 'quadtree': shifted grids per axis whose free cells are "
        "pooled (1 = the paper's single quadtree; the time grows as its square; 1 to 16).",
    )
    ref_frame: Annotated[int, Field(ge=-50, le=49)] = Field(
        HdaConfig.ref_frame,
        title="Reference frame",
        description="Index of the reference frame among the frames delivered (Python style: "
        "-1 = the last, the closest to the surface, with the finest ground resolution); the "
        "hazard mask and the sites are found in it.",
    )
    fuel_weight_per_kg: NonNegFloat = Field(
        HdaConfig.fuel_weight_per_kg,
        title="Propellant weight",
        description="Weight of guidance's propellant estimate in a site's cost J, per kg "
        "(0 = the paper's cost, unreachable sites still dropped).",
    )
    shadow_percentile: Percentile = Field(
        HdaConfig.shadow_percentile,
        title="Classical shadow percentile",
        description="Detector 'classical': shadows are darker than this percentile of the "
        "intensity (0 to 100) and than shadow_fraction x the median.",
    )
    shadow_fraction: NonNegFloat = Field(
        HdaConfig.shadow_fraction,
        title="Classical shadow fraction",
        description="Detector 'classical': shadows are darker than this fraction of the "
        "median intensity (and than shadow_percentile).",
    )
    edge_percentile: Percentile = Field(
        HdaConfig.edge_percentile,
        title="Classical edge percentile",
        description="Detector 'classical': local contrast (gradient magnitude) above this "
        "percentile (0 to 100) marks rocks and crater rims.",
    )

    def pipeline_config(self) -> HdaConfig:
        """The HDA pipeline's configuration: every key of this section but the harness's
        (selector, imaging window, latency, budget), under HdaConfig's names."""
        values = {_CONFIG_NAMES.get(k, k): v for k, v in self if k not in _HARNESS_KEYS}
        values["second_looks"] = tuple(values["second_looks"])
        return HdaConfig(**values)
