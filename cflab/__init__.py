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
import sys as _sys

# TensorFlow is imported lazily by cflab.models; silence its start-up noise before anything in
# cflab (or a notebook importing cflab first) can import it. Level 3 (C++ FATAL only): on a
# machine without a GPU, TensorFlow 2.22 logs "failed call to cuInit: ... CUDA error" at ERROR
# level, which level 2 still prints; hiding the GPU (CUDA_VISIBLE_DEVICES="") was measured not
# to remove that line (the CUDA platform still initialises), level 3 does. Python-level errors
# still raise. Set TF_CPP_MIN_LOG_LEVEL=0 before importing cflab to see everything.
_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
_os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

__version__ = "0.1.0"

_log = _logging.getLogger(__name__)
_log.addHandler(_logging.NullHandler())
# Quiet by default: only warnings and errors, unless asked (set_log_level, ``-v``, VERBOSE)
# or unless the application set the level of the "cflab" logger before importing cflab.
if _log.level == _logging.NOTSET:
    _log.setLevel(_logging.WARNING)
_HANDLER: list = []


class _StderrHandler(_logging.StreamHandler):
    """A stream handler writing to whatever ``sys.stderr`` is now (a notebook kernel or pytest
    may replace it after the handler was made)."""

    @property
    def stream(self):
        return _sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ assigns it; the property ignores that
        pass


def set_log_level(level: int | str = "INFO") -> None:
    """Show cflab's log messages from ``level`` up (default quiet: ``"WARNING"``).

    Sets the level of the ``cflab`` logger and, the first time, gives it one stderr handler
    (``LEVEL name: message``), so the messages appear in a notebook or a script without
    configuring :mod:`logging`; an application that configures logging itself need not call
    this. ``"DEBUG"`` also shows expected trial outcomes, e.g. a gain-search trial stopped by
    the force ceiling.

    >>> import logging, cflab
    >>> cflab.set_log_level("DEBUG")
    >>> logging.getLogger("cflab").getEffectiveLevel() == logging.DEBUG
    True
    >>> cflab.set_log_level("WARNING")  # back to the default
    """
    if isinstance(level, str):
        name = level.upper()
        if name not in ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"):
            raise ValueError(f"set_log_level: level must be DEBUG, INFO, WARNING, ERROR or "
                             f"CRITICAL, got {level!r}")
        level = getattr(_logging, name)
    _log.setLevel(level)
    if not _HANDLER:
        h = _StderrHandler()
        h.setFormatter(_logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        _log.addHandler(h)
        _HANDLER.append(h)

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
    "quick_from_env": "cflab._io",
}

__all__ = ["__version__", "set_log_level", *_EXPORTS]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'cflab' has no attribute {name!r}")
    value = getattr(_importlib.import_module(module), name)
    globals()[name] = value  # cache: later look-ups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
