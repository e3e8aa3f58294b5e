"""Training of the hazard network (the `train` extra: torch, onnx, onnxscript).

torch is imported lazily, by `require_torch`, with an error that names the install
command. `hda.train.evaluate` needs only numpy/OpenCV/onnxruntime.
"""

INSTALL_HINT = "pip install -e '.[train]'"


def require_torch():
    """Import and return torch, or raise ImportError naming the install command."""
    try:
        import torch
    except ImportError as e:
        raise ImportError(
            f"training and benchmarking the hazard network need torch: {INSTALL_HINT}"
        ) from e
    return torch
