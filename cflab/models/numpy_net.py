"""A numpy forward pass of the small dense networks, from their trained Keras weights.

Keras ``predict`` costs tens of milliseconds per call (graph dispatch), far too slow for a
single frame in a 33 ms control loop; the networks here are a few small matrix products, so
we run them in numpy. Batch normalisation (inference mode) is folded into the preceding Dense
layer; dropout is the identity at inference. Equality with Keras is checked in the tests.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from cflab.exceptions import ModelFolderError

__all__ = ["NumpyNet"]


class NumpyNet:
    """Dense → (ReLU) layers as numpy arrays.

    Parameters
    ----------
    weights : list of ndarray
        ``W`` (n_in, n_out) per layer.
    biases : list of ndarray
        ``b`` (n_out,) per layer.
    relu : list of bool
        Whether a ReLU follows each layer.
    """

    def __init__(self, weights, biases, relu):
        if not (len(weights) == len(biases) == len(relu)) or not weights:
            raise ValueError("NumpyNet needs equally many weights, biases and activation flags")
        self.weights = [np.ascontiguousarray(w, dtype=np.float64) for w in weights]
        self.biases = [np.asarray(b, dtype=np.float64) for b in biases]
        self.relu = [bool(r) for r in relu]
        n_in = None
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or b.shape != (w.shape[1],) or (n_in is not None and w.shape[0] != n_in):
                raise ValueError(f"NumpyNet layer {i}: weights {w.shape} and bias {b.shape} do "
                                 "not chain")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise ValueError(f"NumpyNet layer {i}: non-finite weights")
            n_in = w.shape[1]

    @property
    def n_inputs(self) -> int:
        return self.weights[0].shape[0]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Forward pass of (n, n_inputs) or (n_inputs,) inputs."""
        h = np.asarray(x, dtype=np.float64)
        for w, b, r in zip(self.weights, self.biases, self.relu):
            h = h @ w + b
            if r:
                np.maximum(h, 0.0, out=h)
        return h

    @classmethod
    def from_keras(cls, model) -> "NumpyNet":
        """Extract Dense/BatchNormalization/ReLU/Dropout layers of a Sequential Keras model."""
        ws, bs, acts = [], [], []
        for layer in model.layers:
            kind = type(layer).__name__
            if kind == "Dense":
                w, b = (np.asarray(v, dtype=np.float64) for v in layer.get_weights())
                ws.append(w)
                bs.append(b)
                act = layer.get_config().get("activation", "linear")
                if act not in ("linear", "relu"):
                    raise ValueError(f"unsupported activation {act!r} in layer {layer.name}")
                acts.append(act == "relu")
            elif kind == "BatchNormalization":
                gamma, beta, mean, var = (np.asarray(v, dtype=np.float64)
                                          for v in layer.get_weights())
                scale = gamma / np.sqrt(var + layer.epsilon)
                ws[-1] = ws[-1] * scale
                bs[-1] = (bs[-1] - mean) * scale + beta
            elif kind in ("Activation", "ReLU"):
                act = layer.get_config().get("activation", "relu")
                if kind == "Activation" and act != "relu":
                    raise ValueError(f"unsupported activation {act!r} in layer {layer.name}")
                acts[-1] = True
            elif kind in ("Dropout", "InputLayer"):
                continue
            else:
                raise ValueError(f"NumpyNet cannot run layer {layer.name} of type {kind}")
        return cls(ws, bs, acts)

    def save(self, path: str | Path) -> Path:
        """Save as NPZ (no pickle)."""
        arrays = {}
        for i, (w, b, r) in enumerate(zip(self.weights, self.biases, self.relu)):
            arrays[f"W{i}"], arrays[f"b{i}"], arrays[f"relu{i}"] = w, b, np.array(r)
        np.savez(path, n_layers=np.array(len(self.weights)), **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> "NumpyNet":
        """Load what :meth:`save` wrote; a missing, truncated or incomplete file raises
        :class:`cflab.exceptions.ModelFolderError` naming it."""
        try:
            with np.load(path, allow_pickle=False) as z:
                n = int(z["n_layers"])
                return cls([z[f"W{i}"] for i in range(n)], [z[f"b{i}"] for i in range(n)],
                           [bool(z[f"relu{i}"]) for i in range(n)])
        except FileNotFoundError:
            raise ModelFolderError(f"{path}: missing") from None
        except KeyError as exc:
            raise ModelFolderError(f"{path}: incomplete network weights (no array {exc})") from None
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
            size = Path(path).stat().st_size if Path(path).is_file() else 0
            raise ModelFolderError(f"{path}: corrupt network weights ({size} bytes; "
                                   f"{type(exc).__name__}: {exc})") from None
