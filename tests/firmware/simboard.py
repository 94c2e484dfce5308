"""The simavr board helpers now live in :mod:`cflab.hardware.emulators.simavr_board` (the live-twin
bench runs the compiled sketch too); re-exported here for the firmware tests."""

from cflab.hardware.emulators.simavr_board import (  # noqa: F401
    APT_LINE,
    APT_PACKAGES,
    F_CPU_HZ,
    PORTB,
    PORTD,
    BuildError,
    FirmwareBuild,
    SimBoard,
    build_firmware,
    missing_tools,
)
