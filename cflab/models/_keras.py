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


def traced_inference(model, input_shapes):
    """``model(inputs, training=False)`` traced once into a ``tf.function`` with a fixed input
    signature (batch dimension free), returning numpy.

    The eager call of a small Keras model costs milliseconds of Python dispatch per frame (10–16
    ms for the zoo's CNN on this machine), ``predict`` tens; the traced graph runs the same
    weights in a few ms. ``input_shapes``: one ``(h, w, c)`` per model input. The returned
    function takes as many float32 arrays and gives ``np.ndarray``.
    """
    keras()  # quiet TensorFlow first
    import numpy as np  # noqa: PLC0415
    import tensorflow as tf  # noqa: PLC0415

    specs = [tf.TensorSpec((None, *s), tf.float32) for s in input_shapes]
    if len(specs) == 1:
        fn = tf.function(lambda a: model(a, training=False), input_signature=specs)
    else:
        fn = tf.function(lambda *xs: model(list(xs), training=False), input_signature=specs)
    return lambda *xs: np.asarray(fn(*xs))
