"""Hda section placeholder."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from sim.scenario.fields import NonNegFloat, PosFloat, StrictSpec


class HdaSpec(StrictSpec):
    """Site selection: which selector, and the HDA pipeline's settings.

    Frames are taken in the imaging window from t = 0; when it closes the selector runs,
    and its site is handed to guidance after the selection latency.
    """

    selector: Literal["ils", "oracle", "hda"] = Field(
        "ils",
        title="Site selector",
        description="'ils': land blind at the ILS; 'oracle': the truly safe site nearest the "
        "ILS that guidance can reach (from the truth: the upper bound); 'hda': the HDA "
        "pipeline on the imaging window's frames.",
    )
    detector: Literal["labels", "classical", "network"] = Field(
        "labels",
        title="Hazard detector",
        description="Detector of the 'hda' selector: 'labels' (the truth label image: "
        "perfect perception), 'classical' (image processing) or 'network' (the ONNX hazard "
        "network).",
    )
    site_finder: Literal["quadtree", "distance"] = Field(
        "distance",
        title="Site finder",
        description="How the 'hda' selector finds hazard-free regions in the mask: "
        "'distance' (distance transform) or 'quadtree' (the paper's).",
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
        10.0,
        title="VFDE diameter",
        description="Vehicle footprint plus GNC dispersion: the smallest safe diameter, m. "
        "The 'hda' sites must hold it; the oracle and the judge's truly-safe check use a "
        "disc of this diameter.",
    )
    safety_margin_m: NonNegFloat = Field(
        0.5,
        title="Safety margin",
        description="Clearance around detected hazards, m: the 'hda' hazard mask is dilated "
        "by it (converted to pixels at the image centre).",
    )
    max_slope_deg: Annotated[float, Field(gt=0, lt=90)] = Field(
        10.0,
        title="Slope tolerance",
        description="Largest slope of a site's fitted plane for the 'hda' selector, deg; the "
        "oracle uses the smaller of this and success.max_slope_deg.",
    )
    max_hazard_height_m: PosFloat = Field(
        0.3,
        title="Roughness tolerance",
        description="Roughness tolerance of the 'hda' selector, m: the RMS residual of a "
        "site's 3D points about its plane (the paper's hazard height); the oracle's relief "
        "limit is the smaller of this and success.max_hazard_height_m.",
    )
    max_sites: Annotated[int, Field(ge=1)] = Field(
        10,
        title="Most sites",
        description="Most ranked sites the 'hda' selector returns; rank 1 is flown.",
    )
    sfm_features: Annotated[int, Field(ge=100, le=50000)] = Field(
        12000,
        title="SfM features",
        description="Most ORB keypoints the 'hda' structure from motion takes in the "
        "reference frame (the last delivered), inside the candidate sites, spread over an "
        "8 x 6 grid of the image (more: better slopes, slower).",
    )
    model_path: str | None = Field(
        None,
        title="Network model",
        description="ONNX model of detector 'network'; a relative path is relative to the "
        "scenario file's folder (to the working directory when given with --set); null = "
        "the shipped hda/models/hazard_mnv2.onnx.",
    )
    network_safe_bias: float | None = Field(
        None,
        ge=-10.0,
        le=10.0,
        title="Network safe bias",
        description="Network operating point, in logits: subtracted from the safe logit "
        "before the argmax (larger: fewer, surer safe pixels); null = the model's "
        "calibrated one.",
    )
    network_full_resolution: bool = Field(
        False,
        title="Network at full resolution",
        description="Run the network on the full frame instead of resized to the long side "
        "it was trained at (1024 px for the shipped model); slower.",
    )
