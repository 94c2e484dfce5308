"""Lazy, quiet import of Keras (TensorFlow backend)."""

from __future__ import annotations

import os


def keras():
    """Import and return :mod:`keras` with TensorFlow's start-up noise silenced."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")  # see cflab/__init__.py
    os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")
    os.environ.setdefault("KERAS_BACKEND", "tensorflow")
    import keras as _keras  # noqa: PLC0415
    import tensorflow as _tf  # noqa: PLC0415

    # tf.function retracing notices (one model per configuration is expected here)
    _tf.get_logger().setLevel("ERROR")
    return _keras
