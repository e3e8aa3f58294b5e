"""Flight software: hazard detection and site selection (numpy, OpenCV, onnxruntime)."""
