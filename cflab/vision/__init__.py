"""Vision: camera models, calibration, feature extraction."""
