"""Per-pixel class ids shared with the simulator's truth label images.

The simulator writes label images with these ids and every detector returns a class map
in the same ids, so a hazard mask is the same operation whatever produced the map.
"""

import numpy as np

SAFE = 0
ROCK = 1
CRATER = 2
SHADOW = 3
SLOPE = 4  # steep slope
# Truth labels only: ground whose truth is unknown (a DEM's nodata, beyond the modelled
# terrain). Never safe; no detector predicts it, and training and evaluation ignore it
# (the "void" of segmentation benchmarks).
UNKNOWN = 255

# The classes a detector predicts (the network's outputs, in this order).
NAMES = {SAFE: "safe", ROCK: "rock", CRATER: "crater", SHADOW: "shadow", SLOPE: "slope"}
HAZARD_CLASSES = (ROCK, CRATER, SHADOW, SLOPE)
# Every id a truth label image can hold.
LABEL_NAMES = {**NAMES, UNKNOWN: "unknown"}
NOT_SAFE = (*HAZARD_CLASSES, UNKNOWN)


def hazard_mask(class_map: np.ndarray, classes=NOT_SAFE) -> np.ndarray:
    """Union of the hazard classes (and unknown ground) of a class map.

    Args:
        class_map: (H, W) uint8 class ids.
        classes: the ids that count as hazards (default: every id but SAFE).

    Returns:
        (H, W) bool, True where the pixel is a hazard.
    """
    lut = np.zeros(256, dtype=bool)
    lut[list(classes)] = True
    return lut[np.asarray(class_map, dtype=np.uint8)]
