"""scikit-learn-style estimators for the thesis's networks and SVRs.

:class:`DenseForceRegressor` wraps a Keras Sequential network behind ``fit``/``predict``/
``get_params`` so that ``Pipeline([("scale", StandardScaler()), ("model", ...)])`` and
``GridSearchCV`` work; prediction runs through :class:`NumpyNet` (checked equal to Keras).
"""

from __future__ import annotations

import logging

import numpy as np
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.multioutput import MultiOutputRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import LinearSVR
from sklearn.utils.validation import check_is_fitted

from ._keras import keras as _keras
from .configs import ModelConfig
from .numpy_net import NumpyNet

__all__ = ["DenseForceRegressor", "build_network", "make_model", "make_pipeline"]

log = logging.getLogger(__name__)


def build_network(n_inputs: int, layers=(128, 64, 2), *, batch_norm=False, dropout=False,
                  dropout_reading="keep", keep_prob=0.1):
    """A Keras Sequential network as the thesis describes it (see :mod:`cflab.models.configs`).

    Hidden layers: Dense → [BatchNormalization] → ReLU → [Dropout]; output: Dense(2) linear.
    ``dropout_reading="keep"`` uses ``Dropout(rate=1 - keep_prob)``; ``"drop"`` uses
    ``Dropout(rate=keep_prob)``.
    """
    keras = _keras()
    if dropout_reading not in ("keep", "drop"):
        raise ValueError(f"dropout_reading must be 'keep' or 'drop', got {dropout_reading!r}")
    rate = 1.0 - keep_prob if dropout_reading == "keep" else keep_prob
    seq = [keras.Input((n_inputs,))]
    for units in layers[:-1]:
        if batch_norm:
            seq += [keras.layers.Dense(units), keras.layers.BatchNormalization(),
                    keras.layers.Activation("relu")]
        else:
            seq.append(keras.layers.Dense(units, activation="relu"))
        if dropout:
            seq.append(keras.layers.Dropout(rate))
    seq.append(keras.layers.Dense(layers[-1]))
    return keras.Sequential(seq)


class DenseForceRegressor(RegressorMixin, BaseEstimator):
    """Dense network regressing (Fx, Fy) in N from a feature vector.

    Parameters
    ----------
    layers : tuple of int
        Units per Dense layer including the 2 outputs.
    batch_norm, dropout : bool
        Thesis variants (BN before the activation; dropout after it).
    dropout_reading : {"keep", "drop"}
        How to read the thesis's "r = 0.1" (see :mod:`cflab.models.configs`).
    loss : {"mae", "mse"}
    epochs, batch_size : int
    learning_rate : float
        Adam learning rate.
    early_stopping : bool
        Stop on the validation loss (patience ``patience``) and keep the best weights.
    patience : int
    random_state : int
        Seeds Keras (weights, dropout) and the per-epoch shuffling.
    verbose : int
        Log every epoch's losses (``logging`` at INFO) when > 0.

    Attributes
    ----------
    model_ : keras.Model
    net_ : NumpyNet
        The numpy forward pass used by :meth:`predict`.
    history_ : dict
        Per-epoch ``loss`` (and ``val_loss`` with validation data).
    n_features_in_ : int
    """

    def __init__(self, layers=(128, 64, 2), batch_norm=False, dropout=False,
                 dropout_reading="keep", loss="mae", epochs=200, batch_size=16,
                 learning_rate=1e-3, early_stopping=False, patience=20, random_state=0,
                 verbose=0):
        self.layers = layers
        self.batch_norm = batch_norm
        self.dropout = dropout
        self.dropout_reading = dropout_reading
        self.loss = loss
        self.epochs = epochs
        self.batch_size = batch_size
        self.learning_rate = learning_rate
        self.early_stopping = early_stopping
        self.patience = patience
        self.random_state = random_state
        self.verbose = verbose

    def fit(self, X, y, validation_data=None):
        """Train; ``validation_data=(X_val, y_val)`` (already transformed like ``X``)."""
        keras = _keras()
        X = np.asarray(X, dtype=np.float32)
        y = np.asarray(y, dtype=np.float32)
        if X.ndim != 2 or y.shape != (len(X), 2):
            raise ValueError(f"expected X (n, d) and y (n, 2), got {X.shape} and {y.shape}")
        if self.loss not in ("mae", "mse"):
            raise ValueError(f"loss must be 'mae' or 'mse', got {self.loss!r}")
        keras.utils.set_random_seed(int(self.random_state))
        model = build_network(X.shape[1], tuple(self.layers), batch_norm=self.batch_norm,
                              dropout=self.dropout, dropout_reading=self.dropout_reading)
        optimizer = keras.optimizers.Adam(self.learning_rate)
        model.compile(optimizer=optimizer, loss=self.loss)
        if validation_data is not None:
            validation_data = (np.asarray(validation_data[0], np.float32),
                               np.asarray(validation_data[1], np.float32))
        if self.early_stopping and validation_data is None:
            raise ValueError("early_stopping needs validation_data=(X_val, y_val)")
        self.history_ = _train(model, optimizer, X, y, validation_data, loss=self.loss,
                               epochs=int(self.epochs), batch_size=int(self.batch_size),
                               early_stopping=bool(self.early_stopping),
                               patience=int(self.patience), seed=int(self.random_state),
                               verbose=int(self.verbose))
        self.model_ = model
        self.net_ = NumpyNet.from_keras(model)
        self.n_features_in_ = X.shape[1]
        return self

    def predict(self, X):
        """Predict (n, 2) forces in N (numpy forward pass)."""
        check_is_fitted(self, "net_")
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"expected X with {self.n_features_in_} features, got {X.shape}")
        return self.net_(X)

    def predict_keras(self, X):
        """The same prediction through Keras (slow; for checking the numpy path)."""
        check_is_fitted(self, "model_")
        return np.asarray(self.model_.predict(np.asarray(X, np.float32), verbose=0), float)


def _train(model, optimizer, X, y, validation_data, *, loss: str, epochs: int, batch_size: int,
           early_stopping: bool, patience: int, seed: int, verbose: int = 0) -> dict:
    """Mini-batch training, what ``keras.Model.fit`` does here, in one compiled epoch function.

    Same procedure as ``fit(X, y, batch_size, epochs, shuffle=True, validation_data,
    callbacks=[EarlyStopping("val_loss", patience, restore_best_weights=True)])``: every epoch
    a fresh permutation of the training rows (seeded by ``seed``), batches of ``batch_size``
    (the last one smaller), the loss averaged over the batch and both outputs, one Adam step per
    batch (BN in training mode, dropout active); ``loss`` is the epoch's sample-weighted mean of
    the batch losses, ``val_loss`` the loss on the validation rows in inference mode; early
    stopping after ``patience`` epochs without a new lowest ``val_loss``, then the weights of
    the best epoch are restored (Keras 3 restores them at the end of training in any case).
    Keras's ``fit`` machinery (data adapters, metric trackers, callbacks) costs about 4x the
    arithmetic for these small networks, so the epoch loop runs as one ``tf.function``.
    """
    import tensorflow as tf

    n = len(X)
    n_batches = -(-n // batch_size)
    Xt, yt = tf.constant(X, tf.float32), tf.constant(y, tf.float32)
    absolute = loss == "mae"

    def batch_loss(pred, target):
        d = pred - target
        return tf.reduce_mean(tf.abs(d)) if absolute else tf.reduce_mean(tf.square(d))

    variables = model.trainable_variables
    optimizer.build(variables)

    @tf.function
    def run_epoch(perm):
        total = tf.constant(0.0, tf.float32)
        for i in tf.range(n_batches):
            start = i * batch_size
            idx = perm[start:tf.minimum(start + batch_size, n)]
            xb, yb = tf.gather(Xt, idx), tf.gather(yt, idx)
            with tf.GradientTape() as tape:
                lb = batch_loss(model(xb, training=True), yb)
            optimizer.apply_gradients(zip(tape.gradient(lb, variables), variables))
            total += lb * tf.cast(tf.shape(idx)[0], tf.float32)
        return total / n

    val = None
    if validation_data is not None:
        Xv = tf.constant(validation_data[0], tf.float32)
        yv = tf.constant(validation_data[1], tf.float32)

        @tf.function
        def val_loss():
            return batch_loss(model(Xv, training=False), yv)

        val = val_loss
    rng = np.random.default_rng([seed, 16])
    hist = {"loss": []} if val is None else {"loss": [], "val_loss": []}
    best, best_weights, wait = None, None, 0
    for epoch in range(epochs):
        hist["loss"].append(float(run_epoch(tf.constant(rng.permutation(n), tf.int32))))
        if val is not None:
            hist["val_loss"].append(float(val()))
        if verbose:
            log.info("epoch %d/%d: %s", epoch + 1, epochs,
                     ", ".join(f"{k} {v[-1]:.5f}" for k, v in hist.items()))
        if early_stopping:
            current = hist["val_loss"][-1]
            wait += 1
            if best is None or current < best:
                best, best_weights, wait = current, model.get_weights(), 0
            elif wait >= patience and epoch > 0:
                break
    if early_stopping and best_weights is not None:
        model.set_weights(best_weights)
    return hist


def make_model(config: ModelConfig, *, random_state: int = 0, epochs: int | None = None,
               dropout_reading: str = "keep"):
    """The estimator (without scaler) for a :class:`ModelConfig`."""
    if config.method == "SVR":
        # The features of a 1-D family of shapes are nearly collinear, so liblinear's dual
        # solver needs many passes: at 20 000 iterations it stops unconverged on all three
        # rows; 1e6 converges (about 30 s for 106 features).
        return MultiOutputRegressor(LinearSVR(tol=1e-3, max_iter=1_000_000, dual="auto",
                                              random_state=random_state))
    return DenseForceRegressor(layers=config.layers, batch_norm=config.batch_norm,
                               dropout=config.dropout, dropout_reading=dropout_reading,
                               loss=config.loss, epochs=epochs or config.epochs,
                               batch_size=config.batch_size, learning_rate=config.learning_rate,
                               early_stopping=config.early_stopping, random_state=random_state)


def make_pipeline(config: ModelConfig, **kwargs) -> Pipeline:
    """``StandardScaler`` (fitted on the training split only) → model."""
    return Pipeline([("scale", StandardScaler()), ("model", make_model(config, **kwargs))])
