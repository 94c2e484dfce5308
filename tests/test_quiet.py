"""Quiet by default: library logging at WARNING unless asked, expected trial outcomes below
WARNING, no TensorFlow C++/CUDA lines, no kernel noise from the notebook runner, and quick mode
switched by CFLAB_QUICK."""

from __future__ import annotations

import logging
import os
import subprocess
import sys

import pytest

import cflab

from .conftest import REPO


def _env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("TF_CPP_MIN_LOG_LEVEL",)}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")])
    env.update(extra)
    return env


def test_cflab_logger_is_at_warning_unless_the_application_set_it():
    code = ("import logging, cflab; a = logging.getLogger('cflab').level; "
            "logging.getLogger('cflab').setLevel(10); import importlib; importlib.reload(cflab); "
            "print(a, logging.getLogger('cflab').level)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=_env(), check=True).stdout.split()
    assert out == [str(logging.WARNING), str(logging.DEBUG)]


def test_set_log_level():
    try:
        cflab.set_log_level("info")
        assert logging.getLogger("cflab").level == logging.INFO
        with pytest.raises(ValueError, match="got 'loud'"):
            cflab.set_log_level("loud")
    finally:
        cflab.set_log_level("WARNING")


def test_tensorflow_loads_without_cuda_or_cpp_lines():
    """On this GPU-less machine TF 2.22 prints 'failed call to cuInit ... CUDA error' at
    TF_CPP_MIN_LOG_LEVEL=2; cflab sets 3 before TensorFlow can load."""
    code = ("import cflab; from cflab.models._keras import keras; k = keras(); "
            "import numpy as np; m = k.Sequential([k.Input((3,)), k.layers.Dense(2)]); "
            "m.compile('adam', 'mse'); m.fit(np.zeros((4, 3)), np.zeros((4, 2)), verbose=0); "
            "print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(),
                       check=True, timeout=300)
    assert r.stdout.strip() == "ok"
    noisy = [line for line in r.stderr.splitlines()
             if any(w in line.lower() for w in ("cuinit", "cuda", "error", "absl"))]
    assert not noisy, noisy


def test_gain_search_trials_hitting_the_ceiling_log_below_warning(caplog):
    from cflab.experiments.force_control import tune_gains

    with caplog.at_level(logging.DEBUG, logger="cflab"):
        res = tune_gains(0.1, quick=True, kp_grid=[30000.0], kd_grid=[0.0], progress=False)
    assert res.table[0]["penalty"] == 3.0  # all three trial runs tripped: the premise holds
    trips = [r for r in caplog.records if "ceiling" in r.getMessage()]
    assert trips and all(r.levelno == logging.DEBUG for r in trips)
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]


def test_a_single_run_stopped_by_the_ceiling_is_a_warning_not_an_error(caplog):
    from cflab.control import PDConfig
    from cflab.experiments.force_control import run_experiment

    with caplog.at_level(logging.DEBUG, logger="cflab"):
        res = run_experiment(None, "step", PDConfig(30000.0, 0.0, period_s=0.1), quick=True)
    assert res.stop_reason == "ceiling"
    assert any(r.levelno == logging.WARNING and "ceiling" in r.getMessage()
               for r in caplog.records)
    assert not [r for r in caplog.records if r.levelno >= logging.ERROR]


def test_notebook_runner_keeps_the_terminal_quiet(tmp_path):
    """No 'Kernel is running over TCP' (the kernel uses IPC sockets), no kernel log lines on the
    terminal (they go to <executed>.kernel.log), and the kernel is shut down."""
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "language": "python",
                                 "display_name": "Python 3"}
    nb.cells = [nbformat.v4.new_code_cell("QUICK = False", metadata={"tags": ["parameters"]}),
                nbformat.v4.new_code_cell("import os, sys; print(os.getpid()); "
                                          "os.write(2, b'native stderr line\\n')")]
    src = tmp_path / "nb" / "tiny.ipynb"  # papermill runs the kernel in the notebook's folder
    src.parent.mkdir()
    nbformat.write(nb, src)
    # a relative output path, as `make reproduce` passes (papermill changes the directory)
    code = ("from cflab.reporting.notebooks import run_notebook; "
            f"run_notebook({str(src)!r}, 'out/tiny.ipynb', {{'QUICK': True}})")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=_env(),
                       check=True, timeout=300, cwd=tmp_path)
    assert "TCP" not in r.stderr and "native stderr line" not in r.stderr, r.stderr
    assert "IPKernelApp" not in r.stderr, r.stderr
    kernel_log = tmp_path / "out" / "tiny.kernel.log"
    assert "native stderr line" in kernel_log.read_text()
    out = nbformat.read(tmp_path / "out" / "tiny.ipynb", as_version=4)
    pid = int(out.cells[-1].outputs[0]["text"].split()[0])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


@pytest.mark.parametrize(("value", "quick"), [("1", True), ("true", True), ("0", False),
                                              ("", False)])
def test_quick_from_env(monkeypatch, value, quick):
    monkeypatch.setenv("CFLAB_QUICK", value)
    assert cflab.quick_from_env() is quick


def test_quick_from_env_names_a_bad_value(monkeypatch):
    monkeypatch.setenv("CFLAB_QUICK", "maybe")
    with pytest.raises(ValueError, match="CFLAB_QUICK must be 1 or 0.*'maybe'"):
        cflab.quick_from_env()
