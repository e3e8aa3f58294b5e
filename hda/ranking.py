"""Site ranking with the paper's cost J = 10 m^2 / Area + Slope / 10 deg + Roughness / 0.3 m.

An optional reachability callable (guidance's, passed in by the caller; hda never imports
guidance) drops unreachable sites and adds the propellant as a weighted term.
"""

from collections.abc import Callable
from dataclasses import replace

import numpy as np

Reachable = Callable[[np.ndarray], tuple[bool, float]]


def cost_terms(
    area_m2, slope_deg, roughness_m, area_ref_m2=10.0, slope_ref_deg=10.0, roughness_ref_m=0.3
) -> dict:
    """The three terms of the paper's J (each 0..1 for an acceptable site, lower better)."""
    return {
        "area": area_ref_m2 / area_m2 if area_m2 > 0 else float("inf"),
        "slope": slope_deg / slope_ref_deg,
        "roughness": roughness_m / roughness_ref_m,
    }


def rank_sites(
    sites,
    max_slope_deg: float,
    max_roughness_m: float,
    reachable: Reachable | None,
    fuel_weight_per_kg: float,
    max_sites: int | None,
    roughness_measure: str,
):
    """Reject, cost and rank sites. The settings have no defaults here: they are an
    HdaConfig's (`hda.config`, the one set of defaults).

    Args:
        sites: Site objects whose cost_terms hold at least area, slope, roughness (rank and
            cost_J are recomputed).
        max_slope_deg: sites steeper than this are dropped.
        max_roughness_m: sites rougher than this are dropped.
        reachable: optional callable site_W -> (feasible, propellant_kg); infeasible sites
            are dropped (as are sites for which it raises), the propellant is stored and
            adds fuel_weight_per_kg * propellant_kg to J.
        fuel_weight_per_kg: weight of the propellant term [1/kg].
        max_sites: keep at most this many (None: all).
        roughness_measure: 'max' (largest plane residual) or 'rms' (RMS residual) is
            held against max_roughness_m.

    Returns:
        (ranked sites tuple, counts of rejections by reason).
    """
    kept, rejected = [], {"slope": 0, "roughness": 0, "unreachable": 0}
    for s in sites:
        if not s.slope_deg <= max_slope_deg:
            rejected["slope"] += 1
            continue
        roughness = s.roughness_rms_m if roughness_measure == "rms" else s.roughness_m
        if not roughness <= max_roughness_m:
            rejected["roughness"] += 1
            continue
        terms = dict(s.cost_terms)
        prop = None
        if reachable is not None:
            try:
                feasible, prop = reachable(np.asarray(s.centre_W, float))
                prop = float(prop)
            except Exception:  # a failing guidance query must not take HDA down
                feasible = False
            if not feasible or not np.isfinite(prop):
                rejected["unreachable"] += 1
                continue
            terms["fuel"] = fuel_weight_per_kg * prop
        J = float(sum(terms.values()))
        kept.append(replace(s, cost_terms=terms, cost_J=J, propellant_kg=prop))
    kept.sort(key=lambda s: s.cost_J)
    if max_sites is not None:
        kept = kept[:max_sites]
    return tuple(replace(s, rank=i + 1) for i, s in enumerate(kept)), rejected
