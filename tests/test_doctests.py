"""The numpydoc ``Examples`` of the entry points run as doctests (they are documentation that
must stay true)."""

from __future__ import annotations

import doctest
import importlib

import pytest

MODULES = ["cflab", "cflab._validation", "cflab.config", "cflab.rigs", "cflab.dataset",
           "cflab.acquisition", "cflab.vision.calibration", "cflab.models.estimator",
           "cflab.models.workflow", "cflab.control.pd", "cflab.control.loop",
           "cflab.control.controllers", "cflab.camera", "cflab.config.realism",
           "cflab.sim.effects", "cflab._io", "cflab.experiments.prepare",
           "cflab.reporting.report"]


@pytest.mark.parametrize("name", MODULES)
def test_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # examples that write files write them here
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0, f"{name} has no doctest example"
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples failed in {name}"
