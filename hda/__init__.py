"""Flight software: hazard detection and site selection (numpy, OpenCV, onnxruntime).

Entry point: `HdaPipeline(HdaConfig(...)).run(frames, reachable=None) -> HdaResult`.
"""

from hda.config import HdaConfig
from hda.pipeline import HdaPipeline
from hda.types import Candidate, Diagnostics, Frame, HdaResult, PlaneFit, Site

__all__ = [
    "Candidate",
    "Diagnostics",
    "Frame",
    "HdaConfig",
    "HdaPipeline",
    "HdaResult",
    "PlaneFit",
    "Site",
]
