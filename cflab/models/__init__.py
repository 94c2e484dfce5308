"""Force models: the ANN/SVR configurations of Table 3.1, the chapter-4 estimator, ForceEstimator.

TensorFlow/Keras are imported lazily (only when a network is built or trained), with their
start-up noise silenced first (see :mod:`cflab.models._keras`); importing this package and
:class:`ForceEstimator` (a numpy forward pass) never loads them.
"""

from cflab.models.configs import CH4_ESTIMATOR, TABLE_3_1, ModelConfig, get_config
from cflab.models.estimator import ForceEstimator
from cflab.models.metrics import force_metrics
from cflab.models.regressors import DenseForceRegressor, make_model, make_scaled_model
from cflab.models.splits import Split, make_split

__all__ = [
    "ModelConfig", "TABLE_3_1", "CH4_ESTIMATOR", "get_config",
    "DenseForceRegressor", "make_model", "make_scaled_model",
    "force_metrics", "Split", "make_split", "ForceEstimator",
]
