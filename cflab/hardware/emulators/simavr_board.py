"""Build the UNO firmware (arduino-mk) and the simavr bridge; run and observe an emulated board.

Plain functions (no pytest): the firmware tests, the benchmarks and the live-twin bench
(``firmware="simavr"``) use them. Tools are looked up at their
Debian locations (override the Arduino tree with ``ARDUINO_DIR``).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
SKETCH_DIR = FIRMWARE_DIR / "cflab_uno"
BRIDGE_SRC = FIRMWARE_DIR / "simbridge" / "simbridge.c"
ARDUINO_DIR = Path(os.environ.get("ARDUINO_DIR", "/usr/share/arduino"))
SIMAVR_INCLUDE = Path("/usr/include/simavr")

APT_PACKAGES = ("gcc-avr", "avr-libc", "arduino-core-avr", "arduino-mk", "libsimavr-dev", "gcc",
                "make")
APT_LINE = "apt-get install -y " + " ".join(APT_PACKAGES)


def missing_tools() -> list[str]:
    """Human-readable list of missing tools, each with the Debian package that provides it."""
    lib_dirs = [Path("/usr/lib/x86_64-linux-gnu"), Path("/usr/lib/aarch64-linux-gnu"),
                Path("/usr/lib"), Path("/usr/local/lib")]
    checks = [
        ("avr-gcc", shutil.which("avr-gcc"), "gcc-avr"),
        ("avr-g++", shutil.which("avr-g++"), "gcc-avr"),
        ("avr-objcopy", shutil.which("avr-objcopy"), "binutils-avr"),
        ("avr/io.h", Path("/usr/lib/avr/include/avr/io.h").exists(), "avr-libc"),
        (str(ARDUINO_DIR / "hardware/arduino/avr/cores/arduino/Arduino.h"),
         (ARDUINO_DIR / "hardware/arduino/avr/cores/arduino/Arduino.h").exists(),
         "arduino-core-avr"),
        (str(ARDUINO_DIR / "Arduino.mk"), (ARDUINO_DIR / "Arduino.mk").exists(), "arduino-mk"),
        ("make", shutil.which("make"), "make"),
        ("cc", shutil.which("cc") or shutil.which("gcc"), "gcc"),
        (str(SIMAVR_INCLUDE / "sim_avr.h"), (SIMAVR_INCLUDE / "sim_avr.h").exists(),
         "libsimavr-dev"),
        (str(SIMAVR_INCLUDE / "parts/uart_pty.h"), (SIMAVR_INCLUDE / "parts/uart_pty.h").exists(),
         "libsimavr-dev"),
        ("libsimavr.so", any((d / "libsimavr.so").exists() for d in lib_dirs), "libsimavr-dev"),
        ("libsimavrparts.so", any((d / "libsimavrparts.so").exists() for d in lib_dirs),
         "libsimavr-dev"),
    ]
    return [f"{what} (package {pkg})" for what, ok, pkg in checks if not ok]



class BuildError(RuntimeError):
    """Compiling the firmware or the bridge failed."""


@dataclass(frozen=True)
class FirmwareBuild:
    """Paths of the built artefacts."""

    hex: Path
    elf: Path
    bridge: Path
    root: Path


def _run(cmd: list[str], cwd: Path, what: str) -> None:
    proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise BuildError(f"{what} failed ({' '.join(cmd)}):\n{proc.stdout[-4000:]}\n"
                         f"{proc.stderr[-4000:]}")


def build_firmware(root: Path) -> FirmwareBuild:
    """Compile the sketch with arduino-mk and the bridge with cc into ``root``.

    Raises
    ------
    BuildError
        A compiler reported an error (call :func:`missing_tools` first).
    """
    root = Path(root)
    sketch = root / "cflab_uno"
    shutil.copytree(SKETCH_DIR, sketch)
    obj = root / "obj"
    (sketch / "Makefile").write_text(
        f"ARDUINO_DIR = {ARDUINO_DIR}\n"
        f"ARDMK_DIR = {ARDUINO_DIR}\n"
        "AVR_TOOLS_DIR = /usr\n"
        "BOARD_TAG = uno\n"
        f"OBJDIR = {obj}\n"
        "CPPFLAGS += -DDECIMAL_DIG=__DECIMAL_DIG__\n"  # avr-gcc 5.4 vs the core's WString.cpp
        f"include {ARDUINO_DIR}/Arduino.mk\n")
    _run(["make", "-j2"], sketch, "firmware build (arduino-mk)")
    hexes = sorted(obj.glob("*.hex"))
    elfs = sorted(obj.glob("*.elf"))
    if not hexes or not elfs:
        raise BuildError(f"arduino-mk produced no .hex/.elf in {obj}")
    bridge = root / "simbridge"
    cc = shutil.which("cc") or shutil.which("gcc")
    _run([cc, "-O2", "-Wall", f"-I{SIMAVR_INCLUDE}", f"-I{SIMAVR_INCLUDE / 'parts'}", "-o",
          str(bridge), str(BRIDGE_SRC), "-lsimavrparts", "-lsimavr", "-lpthread", "-lutil"],
         root, "simbridge build")
    return FirmwareBuild(hexes[0], elfs[0], bridge, root)


# --------------------------------------------------------------------------- the running board
F_CPU_HZ = 16_000_000
PORTD, PORTB = "PORTD", "PORTB"


@dataclass(frozen=True)
class Event:
    """One line of the bridge's event log."""

    cycle: int
    name: str
    value: int | bytes


class SimBoard:
    """The firmware running in simavr behind a pty, and its parsed event log.

    Attributes
    ----------
    port : str
        The pty slave the firmware's UART0 is bridged to.
    events : list of Event
        Everything the bridge logged so far (call :meth:`poll` to read more).
    """

    def __init__(self, build: FirmwareBuild, workdir: Path, speed: float = 1.0) -> None:
        self.log_path = workdir / f"events-{time.monotonic_ns()}.log"
        self.proc = subprocess.Popen([str(build.bridge), str(build.hex), str(self.log_path),
                                      str(speed)], stdout=subprocess.PIPE,
                                     stderr=subprocess.DEVNULL, text=True)
        self.port = ""
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if line.startswith("PTY "):
                self.port = line.split()[1]
                break
            if not line and self.proc.poll() is not None:
                break
        if not self.port:
            self.close()
            raise RuntimeError("simbridge did not report its pty")
        self.events: list[Event] = []
        self._f = open(self.log_path, "rb")
        self._partial = b""
        self._regs: dict[str, int] = {}
        self.poll()

    def poll(self) -> int:
        """Read new events; return the number of events so far (an index for :meth:`since`)."""
        data = self._partial + self._f.read()
        lines = data.split(b"\n")
        self._partial = lines.pop()
        for raw in lines:
            parts = raw.split(b" ", 2)
            if len(parts) < 3:
                continue
            cycle, name, val = int(parts[0]), parts[1].decode(), parts[2]
            value: int | bytes = bytes.fromhex(val.decode()) if name in ("RX", "TX") else \
                (int(val, 16) if name != "END" else val)
            self.events.append(Event(cycle, name, value))
            if isinstance(value, int):
                self._regs[name] = value
        return len(self.events)

    @property
    def regs(self) -> dict[str, int]:
        """Current value of each watched register (after reading new events)."""
        self.poll()
        return dict(self._regs)

    def since(self, index: int) -> list[Event]:
        """Events logged after :meth:`poll` returned ``index``."""
        self.poll()
        return self.events[index:]

    def edges(self, index: int, reg: str, bit: int, rising: bool = True) -> list[int]:
        """Cycles of the rising (or falling) edges of ``reg`` bit ``bit`` after ``index``."""
        level = self.level_at(index, reg, bit)
        out = []
        for e in self.since(index):
            if e.name == reg:
                new = (e.value >> bit) & 1
                if new != level and bool(new) == rising:
                    out.append(e.cycle)
                level = new
        return out

    def level_at(self, index: int, reg: str, bit: int) -> int:
        """Level of ``reg`` bit ``bit`` just before event ``index``."""
        v = 0
        for e in self.events[:index]:
            if e.name == reg:
                v = e.value
        return (v >> bit) & 1

    def duty(self) -> int:
        """Effective duty (0…255) on D5/OC0B: OCR0B if COM0B1 connects the timer, else the pin
        level."""
        regs = self.regs
        if regs.get("TCCR0A", 0) & (1 << 5):
            return regs.get("OCR0B", 0)
        return 255 if regs.get("PORTD", 0) & (1 << 5) else 0

    def duty_changes(self, index: int) -> list[tuple[int, int]]:
        """``(cycle, duty)`` each time the effective D5 duty changed after ``index``."""
        regs: dict[str, int] = {}
        for e in self.events[:index]:
            if isinstance(e.value, int):
                regs[e.name] = e.value

        def eff() -> int:
            if regs.get("TCCR0A", 0) & (1 << 5):
                return regs.get("OCR0B", 0)
            return 255 if regs.get("PORTD", 0) & (1 << 5) else 0

        out, last = [], eff()
        for e in self.since(index):
            if e.name in ("TCCR0A", "OCR0B", "PORTD"):
                regs[e.name] = e.value
                d = eff()
                if d != last:
                    out.append((e.cycle, d))
                    last = d
        return out

    def lines(self, index: int, kind: str) -> list[Event]:
        """``RX`` (received by the firmware) or ``TX`` line events after ``index``."""
        return [e for e in self.since(index) if e.name == kind]

    def close(self) -> None:
        """Stop the simulation."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout:
            self.proc.stdout.close()
        if hasattr(self, "_f"):
            self._f.close()
