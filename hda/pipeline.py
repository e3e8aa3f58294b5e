"""The HDA pipeline: detect, mask, find candidates, reconstruct, fit planes, rank."""

import time
from collections.abc import Sequence
from dataclasses import replace

import cv2
import numpy as np

from hda import footprint as fp
from hda.config import HdaConfig
from hda.detectors import make_detector
from hda.labels import NOT_SAFE, SHADOW, hazard_mask
from hda.planes import fit_plane
from hda.ranking import Reachable, cost_terms, rank_sites
from hda.relief import ortho_patches, p_unsafe
from hda.sfm import Sfm
from hda.shading import DARK_REF, SHADING_REF, site_shading, to_gray
from hda.sites import make_finder
from hda.types import Diagnostics, Frame, HdaResult, Site

STAGES = ("detection", "mask", "site_finding", "sfm", "plane_fits", "ranking", "total")


def check_frame(f) -> str | None:
    """Why a frame is unusable, or None if it is fine."""
    if not isinstance(f, Frame):
        return f"not a Frame: {type(f).__name__}"
    img = np.asarray(f.image)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or min(img.shape[:2]) < 32:
        return f"image must be (H, W, 3) uint8 with H, W >= 32, got {img.shape} {img.dtype}"
    for name, a, shape in (("K", f.K, (3, 3)), ("R_WC", f.R_WC, (3, 3)), ("r_W", f.r_W, (3,))):
        a = np.asarray(a, float)
        if a.shape != shape or not np.all(np.isfinite(a)):
            return f"{name} must be finite with shape {shape}"
    R = np.asarray(f.R_WC, float)
    if np.abs(R.T @ R - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
        return "R_WC is not a rotation"
    K = np.asarray(f.K, float)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        return "K has a non-positive focal length"
    if f.labels is not None and np.shape(f.labels) != img.shape[:2]:
        return f"labels shape {np.shape(f.labels)} does not match image {img.shape[:2]}"
    return None


def _usable_frames(frames) -> tuple[list, str | None]:
    """The frames as a list, and why they cannot be used (None when they can)."""
    try:
        frames = list(frames) if frames is not None else []
    except TypeError:
        return [], "frames is not a sequence"
    if len(frames) == 0:
        return frames, "no frames"
    for i, f in enumerate(frames):
        why = check_frame(f)
        if why:
            return frames, f"frame {i}: {why}"
    if len(frames) < 2:
        return frames, "need at least two frames for structure from motion"
    return frames, None


def _feature_mask(cands, shape) -> np.ndarray:
    """uint8 mask, 255 inside the candidates' boxes: where reference features are kept."""
    feat_mask = np.zeros(shape, np.uint8)
    for cd in cands:
        x0, y0, w, h = cd.box_px
        feat_mask[max(y0, 0) : y0 + h, max(x0, 0) : x0 + w] = 255
    return feat_mask


def _rejection_summary(rejected, counts: dict) -> str:
    """'reason: count, ...' of the footprint rejections, then the ranking's."""
    why: dict[str, int] = {}
    for r in rejected:
        if r:
            why[r] = why.get(r, 0) + 1
    for k, n in counts.items():
        if n:
            why[k] = why.get(k, 0) + n
    return ", ".join(f"{k}: {n}" for k, n in why.items())


def _candidate_points(cd, uv_ref: np.ndarray, by_u: np.ndarray, u_sorted: np.ndarray):
    """(boundary polygon in px, indices of the points inside) of a candidate; by_u sorts
    the points by u (u_sorted their u), so only those within its u range are tested."""
    cu, cv = cd.centre_px
    if cd.shape == "disk":
        u_lo, u_hi = cu - cd.size_px / 2, cu + cd.size_px / 2
        boundary = fp.disk_boundary_px(cu, cv, cd.size_px / 2)
    else:
        x0, y0, w, h = cd.box_px
        u_lo, u_hi = x0 - 0.5, x0 + w - 0.5
        boundary = fp.box_boundary_px(x0, y0, w, h)
    near = np.sort(by_u[np.searchsorted(u_sorted, u_lo) : np.searchsorted(u_sorted, u_hi, "right")])
    u, v = uv_ref[near, 0], uv_ref[near, 1]
    if cd.shape == "disk":
        return boundary, near[np.hypot(u - cu, v - cv) <= cd.size_px / 2]
    in_box = (u >= x0 - 0.5) & (u < x0 + w - 0.5) & (v >= y0 - 0.5) & (v < y0 + h - 0.5)
    return boundary, near[in_box]


class HdaPipeline:
    """Hazard detection and site selection over a window of frames.

    Built once (holds the detector, the site finder and the ORB objects), then `run` per
    imaging window.

    Args:
        config: HdaConfig (defaults if None).
    """

    def __init__(self, config: HdaConfig | None = None):
        self.config = config or HdaConfig()
        c = self.config
        self.detector = make_detector(c)
        self.finder = make_finder(c)
        self.sfm = Sfm(
            c.n_orb_features,
            c.orb_grid,
            c.orb_fast_threshold,
            c.sfm_matcher,
            c.ratio_test,
            c.max_hamming,
            c.subpixel,
            c.epipolar_px,
            c.reproj_px,
            c.min_parallax_deg,
        )

    def dilate(self, hazard, frame: Frame) -> np.ndarray:
        """Dilate a hazard mask by the safety margin, converted to pixels at the image
        centre with the footprint model on z = 0 (across and along track differ)."""
        m = self.config.safety_margin_m
        if m <= 0:
            return hazard
        h, w = hazard.shape
        ra, rl = fp.ground_resolution_m_per_px(
            (w - 1) / 2, (h - 1) / 2, frame.K, frame.R_WC, frame.r_W
        )
        if not (np.isfinite(ra) and np.isfinite(rl)):
            ra = rl = 1.0
        kx, ky = max(1, round(m / ra)), max(1, round(m / rl))
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * kx + 1, 2 * ky + 1))
        return cv2.dilate(hazard.astype(np.uint8), k).astype(bool)

    def min_size_px(self, frame: Frame, shape) -> float:
        """Smallest VFDE extent over the image (z = 0): a prefilter for the finders."""
        h, w = shape
        vv, uu = np.meshgrid(np.linspace(0, h - 1, 5), np.linspace(0, w - 1, 5), indexing="ij")
        ext = fp.vfde_extents_px(
            np.column_stack([uu.ravel(), vv.ravel()]),
            self.config.vfde_m,
            frame.K,
            frame.R_WC,
            frame.r_W,
        )
        sizes = ext.min(axis=1)[np.isfinite(ext).all(axis=1)]
        return 0.8 * float(sizes.min()) if sizes.size else 8.0

    def run(self, frames: Sequence[Frame], reachable: Reachable | None = None) -> HdaResult:
        """Run HDA on a window of frames.

        The strict pass first (the paper's: every hazard class in the mask, a whole
        VFDE); when it ranks no site, the configured second looks in order
        (`HdaConfig.second_looks`). Bad input never raises: it gives an HdaResult with no
        sites and a reason.

        Args:
            frames: two or more frames with navigation poses.
            reachable: optional callable site_W -> (feasible, propellant_kg).

        Returns:
            HdaResult with sites sorted by J (rank 1 best).
        """
        t0 = time.perf_counter()
        timings = dict.fromkeys(STAGES, 0.0)

        def done(reason, diag=None, sites=(), look=None):
            timings["total"] = time.perf_counter() - t0
            return HdaResult(
                tuple(sites), reason if not sites else None, diag or Diagnostics(), timings, look
            )

        frames, why = _usable_frames(frames)
        if why:
            return done(why)
        ref_index = self.config.ref_frame % len(frames)
        ref = frames[ref_index]
        t = time.perf_counter()
        try:
            class_map = self.detector.detect(ref)
        except (ValueError, FileNotFoundError) as e:
            return done(f"detection failed: {e}")
        timings["detection"] = time.perf_counter() - t
        reasons = []
        for look in (None, *self.config.second_looks):
            ranked, diag, why = self._pass(frames, ref_index, class_map, reachable, timings, look)
            if ranked:
                return done(None, diag, ranked, look)
            reasons.append(why if look is None else f"{look}: {why}")
        return done("; ".join(reasons), diag)

    def _pass(self, frames, ref_index, class_map, reachable, timings, look):
        """One look for sites: mask, candidates, SfM, plane fits, ranking.

        Returns (ranked sites, Diagnostics, why none)."""
        c = self.config
        ref = frames[ref_index]
        # What the looks change: both second looks take shadow for ground to verify;
        # 'least_bad' also takes smaller regions and spends the safety margin.
        least_bad = look == "least_bad"
        t = time.perf_counter()
        shadow = class_map == SHADOW if look is not None else None
        classes = NOT_SAFE if shadow is None else tuple(k for k in NOT_SAFE if k != SHADOW)
        mask = hazard_mask(class_map, classes)
        if not least_bad:
            mask = self.dilate(mask, ref)
        timings["mask"] += time.perf_counter() - t
        diag = dict(mask=mask, class_map=class_map, ref_index=ref_index)
        if mask.all():
            return (), Diagnostics(**diag), "no hazard-free area in the mask"
        diameter_m = c.least_bad_diameter_m if least_bad else c.vfde_m

        t = time.perf_counter()
        cells = []
        min_px = self.min_size_px(ref, mask.shape)
        if least_bad:
            min_px *= diameter_m / c.vfde_m
        cands = self.finder.find(mask, min_px, cells)[: c.max_candidates]
        timings["site_finding"] += time.perf_counter() - t
        diag.update(quadtree_cells=cells, candidates=cands)
        if not cands:
            return (), Diagnostics(**diag), "no hazard-free region large enough for the VFDE"

        t = time.perf_counter()
        # Reference features only where they are used: inside the candidates.
        pc = self.sfm.reconstruct(frames, ref_index, _feature_mask(cands, mask.shape))
        timings["sfm"] += time.perf_counter() - t
        diag.update(
            points_W=pc.points_W,
            points_px=pc.uv_ref,
            n_keypoints=pc.n_keypoints,
            n_matches=pc.n_matches,
        )
        if len(pc.points_W) < c.min_points_per_site:
            return (), Diagnostics(**diag), f"too few 3D points ({len(pc.points_W)})"

        t = time.perf_counter()
        sites, fits, rejected = self._assess(cands, pc, ref, diameter_m, shadow)
        timings["plane_fits"] += time.perf_counter() - t
        diag.update(plane_fits=fits, rejected=rejected)

        t = time.perf_counter()
        ranked, counts = self._rank(sites, reachable)
        timings["ranking"] += time.perf_counter() - t
        if not ranked:
            summary = _rejection_summary(rejected, counts)
            return (), Diagnostics(**diag), f"no candidate passed the checks ({summary})"
        return ranked, Diagnostics(**diag), None

    def _shadow_seen(self, cd, shadow: np.ndarray, u: np.ndarray, v: np.ndarray) -> bool:
        """Whether a candidate's shadowed part is small, or holds enough SfM points (so
        that its plane fit speaks for the ground under the shadow)."""
        x0, y0, w, h = cd.box_px
        box = shadow[max(y0, 0) : y0 + h, max(x0, 0) : x0 + w]
        if box.size == 0 or box.mean() <= self.config.shadow_max_unverified:
            return True
        ui = np.clip(np.rint(u).astype(int), 0, shadow.shape[1] - 1)
        vi = np.clip(np.rint(v).astype(int), 0, shadow.shape[0] - 1)
        return int(shadow[vi, ui].sum()) >= self.config.shadow_min_points

    def _rank(self, sites, reachable: Reachable | None):
        """Drop, cost and rank the assessed sites (`hda.ranking.rank_sites`)."""
        c = self.config
        return rank_sites(
            sites,
            c.max_slope_deg,
            c.max_roughness_m,
            reachable,
            c.fuel_weight_per_kg,
            c.max_sites,
            c.roughness_measure,
        )

    def _image_terms(self, gray, centre_W, normal_W, ref: Frame) -> dict:
        """The shading and dark terms of J for a site's disc (0 where it is off the
        image or too small to measure; `hda.shading.site_shading`)."""
        c = self.config
        seen = site_shading(
            gray, centre_W, normal_W, c.vfde_m / 2, ref.K, ref.R_WC, ref.r_W, c.shading_blur_m
        )
        terms = {}
        for name, weight, value, ref_value in (
            ("shading", c.shading_weight, seen.spread, SHADING_REF),
            ("dark", c.dark_weight, seen.dark_fraction, DARK_REF),
        ):
            if weight > 0:
                terms[name] = weight * value / ref_value if value >= 0 else 0.0
        return terms

    def _assess(self, cands, pc, ref, diameter_m: float, shadow: np.ndarray | None = None):
        """Plane fit and footprint check of each candidate; unranked Sites.

        diameter_m: the smallest region accepted (the VFDE, or less for 'least_bad').
        shadow: (H, W) bool where the reference frame is shadow, when shadow is unknown
            ground to be verified (None: shadow was a hazard of the mask)."""
        c = self.config
        sites, fits, rejected = [], [], []
        gray = to_gray(ref.image) if c.shading_weight > 0 or c.dark_weight > 0 else None
        # Points sorted by u: each candidate tests only the points within its u range.
        by_u = np.argsort(pc.uv_ref[:, 0], kind="stable")
        u_sorted = pc.uv_ref[by_u, 0]
        for cd in cands:
            cu, cv = cd.centre_px
            boundary, inside = _candidate_points(cd, pc.uv_ref, by_u, u_sorted)
            P = pc.points_W[inside]
            if len(P) < c.min_points_per_site:
                fits.append(None)
                rejected.append("too few 3D points")
                continue
            if shadow is not None and not self._shadow_seen(
                cd, shadow, pc.uv_ref[inside, 0], pc.uv_ref[inside, 1]
            ):
                fits.append(None)
                rejected.append("shadow without 3D points")
                continue
            fit = fit_plane(P, c.plane_fit, c.paper_shift_m)
            if c.outlier_mad_k > 0:
                # Gross SfM outliers (mis-tracks) are not relief: drop points far beyond the
                # robust spread, never closer than the hazard tolerance, and refit once.
                res = np.abs(P @ fit.normal_W - fit.d_m)
                lim = max(c.outlier_mad_k * 1.4826 * np.median(res), c.max_roughness_m)
                if (res <= lim).sum() >= c.min_points_per_site and (res > lim).any():
                    fit = fit_plane(P[res <= lim], c.plane_fit, c.paper_shift_m)
            fits.append(fit)
            area, radius, centre = fp.region_on_plane(
                boundary, cd.centre_px, ref.K, ref.R_WC, ref.r_W, fit.normal_W, fit.d_m
            )
            if not np.isfinite(area) or 2 * radius < diameter_m:
                rejected.append("footprint smaller than the VFDE")
                continue
            if c.max_divert_m is not None and np.hypot(centre[0], centre[1]) > c.max_divert_m:
                rejected.append("beyond the divert range")
                continue
            rejected.append(None)
            roughness = fit.roughness_rms_m if c.roughness_measure == "rms" else fit.roughness_m
            terms = cost_terms(
                area, fit.slope_deg, roughness, 10.0, c.max_slope_deg, c.max_roughness_m
            )
            if gray is not None:
                terms.update(self._image_terms(gray, centre, fit.normal_W, ref))
            sites.append(
                Site(
                    0,
                    centre,
                    area,
                    radius,
                    fit.slope_deg,
                    fit.roughness_m,
                    fit.roughness_rms_m,
                    float("nan"),
                    fit.n_points,
                    terms,
                    (float(cu), float(cv)),
                )
            )
        if c.relief_weight > 0 and sites:
            sites = self._with_relief_terms(sites, ref)
        return sites, fits, rejected

    def _with_relief_terms(self, sites, ref: Frame) -> list:
        """The sites with the relief term of J: relief_weight times the relief network's
        P(unsafe) on the site's ortho patch (`hda.relief`). Where the patch leaves the
        frame the network cannot judge the disc, and unseen ground is not shown safe: P = 1."""
        centres = np.array([s.centre_W for s in sites], float)
        patches, whole = ortho_patches(ref.image, centres, ref.K, ref.R_WC, ref.r_W)
        p = p_unsafe(patches)
        weight = self.config.relief_weight
        return [
            replace(s, cost_terms={**s.cost_terms, "relief": weight * (float(pk) if ok else 1.0)})
            for s, pk, ok in zip(sites, p, whole, strict=True)
        ]
