"""Serial-link round trips: the real firmware in simavr vs the Python emulated board.

One ``PING`` request/response through :class:`cflab.hardware.serial_link.SerialLink` over a pty,
and one ``MOVE 3`` (3 micro-steps at 800 Hz + the 50 ms settle delay), side by side. The simavr
rows are skipped (with a remark) when the firmware tools are not installed.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks.common import Result, measure
from cflab.config import SerialPortConfig, StageConfig
from cflab.hardware.emulators.uno import EmulatedBoard
from cflab.hardware.serial_link import SerialLink


def _rows(link: SerialLink, label: str, remark: str) -> list[Result]:
    moves = iter([3, -3] * 1000)
    return [
        measure(f"serial PING round trip ({label})", link.ping, n=200, warmup=5, remark=remark),
        measure(f"serial MOVE 3 + 50 ms settle ({label})",
                lambda: link.stage.move_steps(next(moves)), n=20, warmup=2, remark=remark),
    ]


def run() -> list[Result]:
    """Round-trip times, median and p99, for both boards."""
    stage = StageConfig()
    results: list[Result] = []
    with EmulatedBoard() as board:
        link = SerialLink(SerialPortConfig(port=board.port), stage)
        try:
            results += _rows(link, "Python emulated board", "pty + thread")
        finally:
            link.close()

    try:
        from cflab.hardware.emulators.simavr_board import (
            APT_LINE,
            SimBoard,
            build_firmware,
            missing_tools,
        )
    except ImportError as exc:  # pragma: no cover - the module is part of cflab
        return results + [Result("serial PING round trip (simavr firmware)", float("nan"),
                                 float("nan"), 0, f"skipped: {exc}")]
    missing = missing_tools()
    if missing:
        return results + [Result("serial PING round trip (simavr firmware)", float("nan"),
                                 float("nan"), 0, f"skipped: missing {', '.join(missing)}; "
                                                  f"{APT_LINE}")]
    with tempfile.TemporaryDirectory(prefix="bench-serial-") as tmp:
        build = build_firmware(Path(tmp))
        sim = SimBoard(build, Path(tmp))
        try:
            link = SerialLink(SerialPortConfig(port=sim.port, timeout_s=3.0), stage)
            try:
                results += _rows(link, "simavr firmware", "ATmega328P @16 MHz, 115200 Bd")
            finally:
                link.close()
        finally:
            sim.close()
    return results
