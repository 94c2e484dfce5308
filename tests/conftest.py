"""Shared fixtures: a scratch data/figures tree for notebook runs, quick-mode parameters."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
os.environ.setdefault("TF_ENABLE_ONEDNN_OPTS", "0")
os.environ.setdefault("MPLBACKEND", "Agg")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def notebook_workspace(tmp_path_factory) -> dict:
    """One data/ and figures/ folder shared by all notebooks of a test session (run in order)."""
    root = tmp_path_factory.mktemp("nbws")
    (root / "data").mkdir()
    (root / "figures").mkdir()
    return {"root": root, "data": root / "data", "figures": root / "figures",
            "executed": root / "executed"}


@pytest.fixture(scope="session")
def estimator(tmp_path_factory):
    """A real ForceEstimator trained quickly on a small twin data set (control tests)."""
    from cflab.control.estimator_setup import load_or_train_estimator

    return load_or_train_estimator(tmp_path_factory.mktemp("ctl_est"), quick=True, seed=0)
