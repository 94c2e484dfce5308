"""Package basics: version, library logging, no TensorFlow noise, light import."""

from __future__ import annotations

import logging
import subprocess
import sys

import cflab


def test_version():
    assert isinstance(cflab.__version__, str) and cflab.__version__.count(".") == 2


def test_null_handler_on_package_logger():
    handlers = logging.getLogger("cflab").handlers
    assert any(isinstance(h, logging.NullHandler) for h in handlers)


def test_import_sets_tf_quiet_and_does_not_import_tensorflow():
    code = ("import os, sys, cflab; print(os.environ['TF_CPP_MIN_LOG_LEVEL'], "
            "os.environ['TF_ENABLE_ONEDNN_OPTS'], 'tensorflow' in sys.modules)")
    env = {k: v for k, v in __import__("os").environ.items()
           if k not in ("TF_CPP_MIN_LOG_LEVEL", "TF_ENABLE_ONEDNN_OPTS")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         check=True).stdout.split()
    assert out == ["3", "0", "False"]


def test_cli_version():
    out = subprocess.run([sys.executable, "-m", "cflab", "version"], capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == cflab.__version__
