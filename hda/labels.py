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

NAMES = {SAFE: "safe", ROCK: "rock", CRATER: "crater", SHADOW: "shadow", SLOPE: "slope"}
HAZARD_CLASSES = (ROCK, CRATER, SHADOW, SLOPE)


def hazard_mask(class_map: np.ndarray, classes=HAZARD_CLASSES) -> np.ndarray:
    """Union of the hazard classes of a class map.

    Args:
        class_map: (H, W) uint8 class ids.
        classes: the ids that count as hazards.

    Returns:
        (H, W) bool, True where the pixel is a hazard.
    """
    lut = np.zeros(256, dtype=bool)
    lut[list(classes)] = True
    return lut[np.asarray(class_map, dtype=np.uint8)]
