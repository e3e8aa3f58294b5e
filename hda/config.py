"""Configuration of the HDA pipeline (frozen: a mistyped override fails loudly)."""

from dataclasses import dataclass

# The second looks of the pipeline, in the order it tries them (see HdaConfig.second_looks).
SECOND_LOOKS = ("shadow_verified", "least_bad")
MATCHERS = ("guided", "guided_checked", "bf")  # hda.sfm's ways of matching features
# The network input long sides a model may declare and a run may ask for [px].
LONG_SIDE_RANGE_PX = (32, 8192)


@dataclass(frozen=True)
class HdaConfig:
    """HDA settings. Defaults follow the paper where it gives a number, and are the one
    set of defaults: a scenario's ``hda`` section (`sim.scenario.HdaSpec`) takes its
    defaults from here, so a scenario that sets nothing flies these.

    Attributes:
        detector: name of a registered detector (`hda.detectors.DETECTORS`): 'labels'
            (truth labels, perfect perception), 'classical' or 'network'.
        site_finder: name of a registered site finder (`hda.sites.SITE_FINDERS`):
            'distance' (distance transform) or 'quadtree' (the paper's).
        vfde_m: vehicle footprint plus GNC dispersion: the minimum safe diameter [m].
        safety_margin_m: extra clearance added around hazards by dilating the mask [m].
        max_slope_deg: slope tolerance [deg].
        max_roughness_m: roughness tolerance [m] (the paper's 0.3 m hazard height).
        roughness_measure: which plane residual is held against it and enters J: 'rms'
            (default) or 'max'. SfM points scatter about 0.2 m at 566 m range, so the
            largest residual measures the noise, not the ground; hazards of 0.3 m are
            found by the detector and the mask.
        plane_fit: 'tls' (total least squares) or 'paper' (G p = 1 in shifted coordinates).
        paper_shift_m: height of the coordinate origin above the points' centroid for the
            paper's plane fit (so the plane never passes through the origin) [m].
        n_orb_features: ORB keypoints kept in the reference frame, inside the candidate
            sites (spread over a grid).
        orb_grid: (cols, rows) of the grid the keypoints are spread over.
        orb_fast_threshold: FAST threshold of ORB (low: more corners on smooth regolith).
        sfm_matcher: 'guided' (tracks through the known-pose homography, the fast
            default), 'guided_checked' (the same with forward-backward and descriptor
            checks: the earlier default, twice the time) or 'bf' (brute-force ORB
            matching); `hda.sfm`.
        ratio_test: Lowe ratio for the two nearest Hamming neighbours ('bf').
        max_hamming: matches with a larger descriptor distance are dropped ('bf',
            'guided_checked').
        subpixel: refine 'bf' matches with pyramidal Lucas-Kanade (ORB keypoints are
            integer pixels at pyramid level 0 and coarser above; depth from a short,
            forward-looking baseline needs sub-pixel accuracy).
        epipolar_px: max distance of a match from its epipolar line (known poses) [px].
        reproj_px: max reprojection error of a triangulated point in any view [px].
        min_parallax_deg: points whose rays meet at a smaller angle are dropped.
        outlier_mad_k: plane fits drop points further than this many robust sigmas
            (1.4826 MAD of the residuals, at least max_roughness_m) and refit once; 0 off.
        max_sites: most sites returned.
        max_candidates: most candidates passed to the 3D checks (largest first).
        min_points_per_site: fewest 3D points for a plane fit.
        quadtree_min_cell_px: quadtree cells are not split below this side [px].
        quadtree_shifts: shifted quadtree grids per axis whose free cells are pooled
            (1: the paper's single quadtree; see hda.sites.QuadtreeFinder).
        ref_frame: index of the reference frame in the window (-1: the last, the
            closest to the surface, so the finest ground resolution).
        fuel_weight_per_kg: weight of the propellant term in J when a reachability
            callable is given [1/kg].
        shadow_percentile: classical detector: shadows are darker than this percentile...
        shadow_fraction: ...times this fraction of the median intensity.
        edge_percentile: classical detector: local contrast above this percentile marks
            rocks and crater rims.
        network_model: path of the ONNX model (None: the packaged hda/models/hazard_mnv2.onnx).
        network_safe_bias: the network's operating point: subtracted from the safe logit
            before the argmax (larger: fewer, surer safe pixels). None: the value
            calibrated on the validation split and stored in the model's metadata.
        second_looks: what the pipeline tries, in order, when the strict pass (the paper's:
            every hazard class in the mask, a whole VFDE) ranks no site; () is the paper's
            strict configuration. 'shadow_verified': shadow is unknown ground, not proven
            hazard: candidates may hold shadow where the structure from motion has points
            on it and the plane fit says flat and smooth. 'least_bad': as before, with
            regions down to least_bad_diameter_m instead of the VFDE and
            no safety margin around the hazards (less margin for the landing error and
            for outlines, still vetted by the plane fit): better than the un-vetted ILS. The result says which one
            found the sites (`HdaResult.second_look`).
        shadow_min_points: 'shadow_verified': fewest SfM points on a candidate's shadowed
            pixels when shadow covers more than shadow_max_unverified of it.
        shadow_max_unverified: share of a candidate that may be shadow without points on it.
        shading_weight: weight of the shading term in J, the site's brightness spread
            (low-passed by shading_blur_m) over `hda.shading.SHADING_REF`
            (`hda.shading.site_shading`: relief the structure from motion cannot resolve
            still shades the ground). 0 with dark_weight 0 (the defaults) is the paper's J;
            the shipped scenarios set both to 0.5 (README, "Why top sites fail").
        shading_blur_m: the low-pass of the shading spread, on the ground [m].
        dark_weight: weight of the dark term in J, the share of the site's disc darker
            than `hda.shading.DARK_LEVEL` of its median over `hda.shading.DARK_REF` (the
            small shadows of rocks and sharp relief the detector leaves out).
        relief_weight: weight of the relief term in J, the relief network's probability
            that the site's 10 m disc is not truly safe (`hda.relief`: relief a little over
            the 0.3 m limit, which SfM cannot resolve, seen in the image). 0 (the default)
            is the paper's J.
        max_divert_m: sites whose centre lies farther than this from the ILS (W's origin),
            horizontally, are dropped [m]: the divert range the mission allows (None: any
            site in view; the simulator sets it to the reach of its terrain's truth,
            `sim.scenario.ScenarioSpec.divert_range_m`).
        least_bad_diameter_m: 'least_bad': the smallest region diameter accepted [m] (the
            lander's footpads span about 4.6 m).
        network_full_resolution: run the network on the frame at its own size instead of
            resizing it to the 1024 px long side it was trained at (finds more small rocks
            on a 2592 x 1944 camera, about 9x slower; see hda/models/MODEL_CARD.md).
        network_precision: 'int8' (the default: the static INT8 quantization
            hda/models/hazard_mnv2_int8.onnx, every figure of its card within a point of
            float at 0.75 to 0.8 of the time, hda/models/MODEL_CARD_int8.md) or 'float'
            (hda/models/hazard_mnv2.onnx). It picks the packaged model: with network_model
            set, that file runs at its own precision (its metadata) and this is not used.
        network_flips: test-time flips: 1 (the frame as it is), 2 (and its left-right
            mirror) or 4 (and its two other mirrors); the network's logits of the views,
            flipped back, are averaged (that many network runs per frame).
        network_long_side_px: the long side the frame is resized to for the network
            (None: the model's own input policy, `long_side_px` in its metadata: 1024 for
            the shipped model). Larger than the frame upsamples it, so small rocks span
            more pixels of the network's stride (see README, "Hazard network").
    """

    detector: str = "labels"
    site_finder: str = "distance"
    vfde_m: float = 10.0
    safety_margin_m: float = 0.5
    max_slope_deg: float = 10.0
    max_roughness_m: float = 0.3
    roughness_measure: str = "rms"
    plane_fit: str = "tls"
    paper_shift_m: float = 1000.0
    n_orb_features: int = 12000
    orb_grid: tuple[int, int] = (8, 6)
    orb_fast_threshold: int = 7
    sfm_matcher: str = "guided"
    ratio_test: float = 0.8
    max_hamming: int = 64
    subpixel: bool = True
    epipolar_px: float = 1.5
    reproj_px: float = 1.0
    min_parallax_deg: float = 0.05
    outlier_mad_k: float = 4.0
    max_sites: int = 10
    max_candidates: int = 60
    min_points_per_site: int = 8
    quadtree_min_cell_px: int = 8
    quadtree_shifts: int = 1
    ref_frame: int = -1
    fuel_weight_per_kg: float = 0.0
    shadow_percentile: float = 2.0
    shadow_fraction: float = 0.35
    edge_percentile: float = 97.0
    network_model: str | None = None
    network_safe_bias: float | None = None
    network_full_resolution: bool = False
    network_precision: str = "int8"
    network_flips: int = 1
    network_long_side_px: int | None = None
    second_looks: tuple[str, ...] = ("shadow_verified", "least_bad")
    shadow_min_points: int = 4
    shadow_max_unverified: float = 0.05
    least_bad_diameter_m: float = 6.0
    max_divert_m: float | None = None
    shading_weight: float = 0.0
    shading_blur_m: float = 2.0
    dark_weight: float = 0.0
    relief_weight: float = 0.0

    def __post_init__(self):
        # The detector and site finder names are checked where they are looked up (the
        # registries, when `hda.pipeline.HdaPipeline` builds them): new ones register there.
        if self.roughness_measure not in ("rms", "max"):
            raise ValueError(f"roughness_measure must be rms|max, got {self.roughness_measure!r}")
        if self.network_precision not in ("float", "int8"):
            raise ValueError(
                f"network_precision must be float|int8, got {self.network_precision!r}"
            )
        if self.sfm_matcher not in MATCHERS:
            raise ValueError(f"sfm_matcher must be {'|'.join(MATCHERS)}, got {self.sfm_matcher!r}")
        if self.plane_fit not in ("tls", "paper"):
            raise ValueError(f"plane_fit must be tls|paper, got {self.plane_fit!r}")
        unknown = set(self.second_looks) - set(SECOND_LOOKS)
        if unknown:
            raise ValueError(
                f"second_looks: unknown {sorted(unknown)} (one of {', '.join(SECOND_LOOKS)})"
            )
        if not 0 < self.least_bad_diameter_m <= self.vfde_m:
            raise ValueError("least_bad_diameter_m must be in (0, vfde_m]")
        if not (self.shading_weight >= 0 and self.dark_weight >= 0 and self.relief_weight >= 0):
            raise ValueError("shading_weight, dark_weight and relief_weight must be >= 0")
        if not self.shading_blur_m > 0:
            raise ValueError("shading_blur_m must be > 0")
        if self.max_divert_m is not None and not self.max_divert_m > 0:
            raise ValueError("max_divert_m must be > 0 (or None: no limit)")
        if self.vfde_m <= 0 or self.safety_margin_m < 0:
            raise ValueError("vfde_m must be > 0 and safety_margin_m >= 0")
