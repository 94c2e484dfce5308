"""cflab: vision-based catheter contact-force estimation and control.

A library plus ordered notebooks reproducing Khodashenas (2022), *Real-time Neural Force
Estimation and Model-free Control of Interventional Catheters*, on a digital twin of the bench
rig (the default backend) or on real hardware.

The names a user starts from are importable from here, lazily (nothing heavy — and never
TensorFlow — is imported until a name is used):

>>> import cflab
>>> with cflab.open_rig(seed=0) as rig:          # the digital twin
...     frame = rig.camera.grab()
>>> frame.shape, frame.dtype.name
((480, 640), 'uint8')

See README.md ("Architecture") for the layers and where each concept lives.
"""

import importlib as _importlib
import logging as _logging
import os as _os

# TensorFlow is imported lazily by cflab.models; silence its start-up noise before anything in
# cflab (or a notebook importing cflab first) can import it.
_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
_os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

__version__ = "0.1.0"

_logging.getLogger(__name__).addHandler(_logging.NullHandler())

#: The front door: public name -> module that defines it.
_EXPORTS = {
    "open_rig": "cflab.rigs",
    "open_manipulator_rig": "cflab.rigs",
    "RigConfig": "cflab.config",
    "load_config": "cflab.config",
    "save_config": "cflab.config",
    "CameraModel": "cflab.camera",
    "load_dataset": "cflab.dataset",
    "acquire": "cflab.acquisition",
    "AcquisitionPlan": "cflab.acquisition",
    "calibrate_chessboard": "cflab.vision.calibration",
    "ForceEstimator": "cflab.models.estimator",
    "train_estimator": "cflab.models.workflow",
    "evaluate_estimator": "cflab.models.workflow",
    "run_loop": "cflab.control.loop",
    "PDForceController": "cflab.control.pd",
    "PDConfig": "cflab.control.pd",
    "CflabError": "cflab.exceptions",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cflab' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value  # cache: later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
