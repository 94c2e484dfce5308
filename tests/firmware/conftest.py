"""Fixtures for the firmware tests: one firmware build per session, a fresh simavr board per test.

Missing tools skip these tests with the apt-get line that installs them, except when ``CI=true``:
then a missing tool fails them.
"""

from __future__ import annotations

import os

import pytest

from cflab.hardware.emulators.simavr_board import (  # noqa: F401
    APT_LINE,
    F_CPU_HZ,
    PORTB,
    PORTD,
    BuildError,
    FirmwareBuild,
    SimBoard,
    build_firmware,
    missing_tools,
)


def _unavailable(msg: str):
    if os.environ.get("CI", "").lower() == "true":
        pytest.fail(f"{msg} (CI=true: missing firmware tools are an error). "
                    f"Install with: {APT_LINE}", pytrace=False)
    pytest.skip(f"{msg}. Install with: {APT_LINE}")


@pytest.fixture(scope="session")
def firmware_build(tmp_path_factory) -> FirmwareBuild:
    """The sketch (arduino-mk) and the bridge (cc), compiled into a temporary directory."""
    missing = missing_tools()
    if missing:
        _unavailable("firmware tools missing: " + ", ".join(missing))
    try:
        return build_firmware(tmp_path_factory.mktemp("firmware"))
    except BuildError as exc:
        pytest.fail(str(exc), pytrace=False)


@pytest.fixture
def sim_board(firmware_build, tmp_path):
    """A fresh emulated UNO running the real firmware (reset state)."""
    board = SimBoard(firmware_build, tmp_path)
    yield board
    board.close()
