"""The estimator zoo (issue 16): seven force estimators on one interface, see
:mod:`cflab.models.zoo.methods`; the rig geometry (:mod:`~cflab.models.zoo.geometry`); the
inverse elastica (:mod:`~cflab.models.zoo.physics`); shared per-frame observations
(:mod:`~cflab.models.zoo.observe`). Importing this package never loads TensorFlow.
"""

from cflab.models.zoo.geometry import RigGeometry, load_geometry
from cflab.models.zoo.methods import (
    METHODS,
    ZooEstimator,
    evaluate_zoo,
    is_zoo_folder,
    load_estimator,
    make_estimator,
)
from cflab.models.zoo.observe import Frames

__all__ = ["METHODS", "ZooEstimator", "make_estimator", "load_estimator", "is_zoo_folder",
           "evaluate_zoo", "RigGeometry", "load_geometry", "Frames"]
