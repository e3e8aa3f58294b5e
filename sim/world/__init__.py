"""The simulated world: terrain and its truth, imported DEMs, the MuJoCo model, physics,
the camera, exact shadows and truth labels. It knows nothing of the harness that flies
in it or of campaigns (an import-linter contract says so)."""
