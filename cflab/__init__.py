"""cflab: vision-based catheter contact-force estimation and control.

A library plus ordered notebooks reproducing Khodashenas (2022), *Real-time Neural Force
Estimation and Model-free Control of Interventional Catheters*, on a digital twin of the bench
rig (the default backend) or on real hardware.
"""

import logging as _logging
import os as _os

# TensorFlow is imported lazily by cflab.models; silence its start-up noise before anything in
# cflab (or a notebook importing cflab first) can import it.
_os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
_os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")

__version__ = "0.1.0"

_logging.getLogger(__name__).addHandler(_logging.NullHandler())

__all__ = ["__version__"]
