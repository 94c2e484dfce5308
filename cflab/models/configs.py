"""The ten configurations of Table 3.1 and the chapter-4 estimator, as described in the thesis.

Reading of the thesis's recipe (DIGEST.md, §3.3.2):

- Layers list the units of every Dense layer including the 2-unit linear output (Fx, Fy);
  hidden layers use ReLU.
- "BN before the activation": Dense (no activation) → BatchNormalization → ReLU.
- "dropout keep-probability r = 0.1": we read r literally as the *keep* probability of
  TensorFlow 1's ``dropout(keep_prob=r)``, i.e. Keras ``Dropout(rate=1 - r) = Dropout(0.9)``
  after every hidden activation. That reading is what makes the thesis's dropout variants
  "fail to converge" (R² 0.218 and 0.328); ``dropout_reading="drop"`` gives ``Dropout(0.1)``.
- Batch 16, 200 epochs, Adam lr 1e-3, MAE loss (chapter 3); the chapter-4 estimator: one
  hidden layer, MSE loss, EarlyStopping on the validation loss (its width is not given; we use
  64 units).
- SVR: one linear SVR per axis, metrics averaged over x and y: scikit-learn ``LinearSVR``'s
  problem (epsilon-insensitive loss with its default epsilon 0, C 1, regularised intercept)
  solved exactly by :class:`cflab.models.regressors.LinearSVRExact` (interior point, certified
  duality gap); liblinear needs ~3e5 passes to meet the thesis's tol 1e-3 on these nearly
  collinear features and ends at a slightly higher objective.

The thesis's test-set values are kept here *as quoted* for the side-by-side table; nothing is
computed from them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["ModelConfig", "TABLE_3_1", "CH4_ESTIMATOR", "get_config"]


@dataclass(frozen=True)
class ModelConfig:
    """One model configuration.

    Attributes
    ----------
    no : int
        Row number in Table 3.1 (0 for the chapter-4 estimator).
    method : {"DNN", "ANN", "SVR"}
    configuration : str
        The thesis's description ("dense", "dense + dropout", ...).
    layers : tuple of int
        Dense units including the output (empty for SVR).
    skip_px : int
        Algorithm 1 column skip; sets the feature dimension.
    feature_dim : int
        Feature dimension the thesis reports for that skip.
    batch_norm, dropout : bool
    loss : {"mae", "mse"}
    epochs, batch_size : int
    learning_rate : float
    early_stopping : bool
    thesis : dict
        Test-set metrics quoted from the thesis (MAE, MSE, R²), or empty.
    """

    no: int
    method: str
    configuration: str
    layers: tuple = ()
    skip_px: int = 15
    feature_dim: int = 36
    batch_norm: bool = False
    dropout: bool = False
    loss: str = "mae"
    epochs: int = 200
    batch_size: int = 16
    learning_rate: float = 1e-3
    early_stopping: bool = False
    thesis: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.method not in ("DNN", "ANN", "SVR"):
            raise ValueError(f"ModelConfig.method must be DNN, ANN or SVR, got {self.method!r}")
        if self.method != "SVR" and (not self.layers or self.layers[-1] != 2):
            raise ValueError(f"ModelConfig.layers must end with the 2 outputs, got {self.layers}")
        if self.loss not in ("mae", "mse"):
            raise ValueError(f"ModelConfig.loss must be 'mae' or 'mse', got {self.loss!r}")

    @property
    def name(self) -> str:
        return f"{self.no}: {self.method} {self.configuration} (skip {self.skip_px})"


def _t(mae, mse, r2):
    return {"mae_N": mae, "mse_N2": mse, "r2": r2}


_A = (128, 64, 2)
TABLE_3_1: tuple[ModelConfig, ...] = (
    ModelConfig(1, "DNN", "dense", (256, 256, 128, 128, 64, 64, 32, 32, 2), 15, 36,
                thesis=_t(0.023, 3.4868e-04, 0.984)),
    ModelConfig(2, "ANN", "dense", _A, 15, 36, thesis=_t(0.021, 3.5274e-04, 0.986)),
    ModelConfig(3, "ANN", "dense", _A, 5, 106, thesis=_t(0.020, 4.4928e-04, 0.978)),
    ModelConfig(4, "ANN", "dense", _A, 24, 22, thesis=_t(0.023, 3.0972e-04, 0.986)),
    ModelConfig(5, "ANN", "dense + dropout", _A, 15, 36, dropout=True,
                thesis=_t(0.0401, 0.0515, 0.218)),
    ModelConfig(6, "ANN", "dense + batch", _A, 15, 36, batch_norm=True,
                thesis=_t(0.023, 5.0931e-04, 0.974)),
    ModelConfig(7, "ANN", "dense + batch + dropout", _A, 15, 36, batch_norm=True, dropout=True,
                thesis=_t(0.0345, 0.022, 0.328)),
    ModelConfig(8, "SVR", "linear", (), 24, 22, thesis=_t(0.025, 3.0705e-03, 0.913)),
    ModelConfig(9, "SVR", "linear", (), 15, 36, thesis=_t(0.028, 1.9133e-03, 0.9449)),
    ModelConfig(10, "SVR", "linear", (), 5, 106, thesis=_t(0.024, 6.2738e-04, 0.982)),
)

#: Chapter 4's estimator: 48 features at skip 10, one hidden layer, MSE loss, EarlyStopping.
CH4_ESTIMATOR = ModelConfig(0, "ANN", "ch4 estimator", (64, 2), 10, 48, loss="mse",
                            early_stopping=True, thesis={"mae_N": 0.012, "mae_std_N": 0.01,
                                                         "r2": 0.99})


def get_config(no: int) -> ModelConfig:
    """Configuration by number: 1–10 (Table 3.1) or 0 (chapter-4 estimator)."""
    if no == 0:
        return CH4_ESTIMATOR
    for c in TABLE_3_1:
        if c.no == no:
            return c
    raise ValueError(f"no model configuration {no}; choose 0 (chapter-4 estimator) or 1-10")
