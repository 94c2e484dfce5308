"""Vision: camera models, calibration, feature extraction."""

# Feature extraction (lazy, so importing cflab.vision stays cheap).
_FEATURE_EXPORTS = {
    "CatheterNotFoundError": "algorithm1", "algorithm1_points": "algorithm1",
    "algorithm1_points_fast": "algorithm1", "centreline_points": "centreline",
    "FeatureSettings": "features", "thesis_dimension": "features",
}


def __getattr__(name):
    if name in _FEATURE_EXPORTS:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_FEATURE_EXPORTS[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
