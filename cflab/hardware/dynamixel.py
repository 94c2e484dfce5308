"""Dynamixel XL430-W250 servos (Protocol 2.0) through ROBOTIS's ``dynamixel_sdk``.

Two servos share one bus (a U2D2 on USB): the catheter handle's roll and its deflection knob.
:class:`DynamixelBus` owns the port and checks every exchange: a communication failure
(no answer, corrupted answer) or a status packet with an error — the alert bit (hardware error:
overload, overheating, voltage...) or a result error (range, limit, access...) — raises
:class:`ServoError`, naming the servo, its ID and the port. :class:`DynamixelServo` works in
radians around a configured zero tick and refuses goals outside its limits
(:class:`ServoLimitError`); the same limits are written to the servo's own position-limit
registers (48/52), so the servo refuses them too.

XL430 control table used: torque enable 64 (1 byte), goal position 116 (4), present position
132 (4), hardware error status 70 (1), max/min position limit 48/52 (4), operating mode 11 (1),
model number 0 (2); 4096 ticks per revolution.
"""

from __future__ import annotations

import logging
import math
import threading
import time

from cflab.config import XL430_TICKS_PER_REV, ServoConfig, ServosConfig
from cflab.devices import DeviceError
from cflab.exceptions import ServoError, ServoLimitError  # noqa: F401

__all__ = ["ServoError", "ServoLimitError", "DynamixelBus", "DynamixelServo", "open_servos",
           "HARDWARE_ERROR_BITS"]

log = logging.getLogger(__name__)

ADDR_OPERATING_MODE = 11
ADDR_MAX_POSITION_LIMIT = 48
ADDR_MIN_POSITION_LIMIT = 52
ADDR_TORQUE_ENABLE = 64
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_GOAL_POSITION = 116
ADDR_PRESENT_POSITION = 132
XL430_MODEL_NUMBER = 1060
POSITION_CONTROL_MODE = 3
RAD_PER_TICK = 2 * math.pi / XL430_TICKS_PER_REV

#: Hardware Error Status (70) bits of the XL430.
HARDWARE_ERROR_BITS = {0: "input voltage error", 2: "overheating", 3: "motor encoder error",
                       4: "electrical shock", 5: "overload"}


def _sdk():
    try:
        import dynamixel_sdk
    except ImportError as exc:  # pragma: no cover
        raise DeviceError(f"the 'dynamixel-sdk' package is not installed ({exc}); "
                          "pip install dynamixel-sdk") from None
    return dynamixel_sdk


def _decode_hw(bits: int) -> str:
    names = [name for b, name in HARDWARE_ERROR_BITS.items() if bits & (1 << b)]
    return ", ".join(names) or f"bits 0x{bits:02X}"


class DynamixelBus:
    """One Protocol 2.0 bus (port + packet handler) with checked register access.

    Parameters
    ----------
    port : str
        Serial device of the bus adapter (or a pty of
        :class:`cflab.hardware.emulators.dynamixel_bus.EmulatedDynamixel`).
    baudrate : int
        Bus speed (XL430 default 57600).
    names : dict, optional
        ID → servo name, for error messages.
    retries : int
        Re-sends after a communication failure (no or corrupted status packet; the SDK waits
        about 34 ms for an answer). Status packets with an error byte are never retried.
    """

    def __init__(self, port: str, baudrate: int = 57600, names: dict | None = None,
                 retries: int = 2) -> None:
        sdk = _sdk()
        self.retries = int(retries)
        self.sdk = sdk
        self.port = port
        self.baudrate = baudrate
        self.names = dict(names or {})
        self._lock = threading.Lock()
        self._port = sdk.PortHandler(port)
        self._packet = sdk.PacketHandler(2.0)
        try:
            opened = self._port.openPort()
        except Exception as exc:  # pyserial raises SerialException (an OSError subclass) or OSError
            raise ServoError(f"cannot open the Dynamixel bus on {port}: {exc}") from None
        if not opened:
            raise ServoError(f"cannot open the Dynamixel bus on {port}")
        if not self._port.setBaudRate(baudrate):
            self._port.closePort()
            raise ServoError(f"Dynamixel bus on {port}: baud rate {baudrate} is not supported")
        log.info("Dynamixel bus on %s at %d baud", port, baudrate)

    def _who(self, dxl_id: int) -> str:
        name = self.names.get(dxl_id)
        return f"servo '{name}' (id {dxl_id})" if name else f"servo id {dxl_id}"

    def _check(self, dxl_id: int, what: str, result: int, error: int) -> None:
        sdk = self.sdk
        who = self._who(dxl_id)
        if result != sdk.COMM_SUCCESS:
            raise ServoError(f"{who} on {self.port}: {what} failed: "
                             f"{self._packet.getTxRxResult(result)}", self.names.get(dxl_id, ""),
                             dxl_id)
        if error:
            hw = 0
            if error & sdk.ERRBIT_ALERT:
                try:
                    hw, r2, e2 = self._txrx(self._packet.read1ByteTxRx, dxl_id,
                                            ADDR_HARDWARE_ERROR_STATUS)
                    if r2 != sdk.COMM_SUCCESS:
                        hw = 0
                except Exception:  # best effort: the alert itself is the error
                    hw = 0
            detail = self._packet.getRxPacketError(error)
            if hw:
                detail = f"hardware error: {_decode_hw(hw)} (status 0x{hw:02X}; torque is off " \
                         "until the servo is rebooted)"
            rest = error & ~sdk.ERRBIT_ALERT
            if hw and rest:
                detail += f"; {self._packet.getRxPacketError(rest)}"
            raise ServoError(f"{who} on {self.port}: {what}: {detail}", self.names.get(dxl_id, ""),
                             dxl_id, error, hw)

    def _txrx(self, fn, *args):
        """Call a ``*TxRx`` SDK function, re-sending after communication failures."""
        for attempt in range(self.retries + 1):
            with self._lock:
                out = fn(self._port, *args)
            result = out[-2]
            if result == self.sdk.COMM_SUCCESS or result == self.sdk.COMM_PORT_BUSY:
                return out
            log.debug("%s on %s: %s (attempt %d)", fn.__name__, self.port,
                      self._packet.getTxRxResult(result), attempt + 1)
        return out

    def write1(self, dxl_id: int, address: int, value: int) -> None:
        """Write one byte; raise :class:`ServoError` on failure or an error status."""
        result, error = self._txrx(self._packet.write1ByteTxRx, dxl_id, address, int(value))
        self._check(dxl_id, f"write {value} to address {address}", result, error)

    def write4(self, dxl_id: int, address: int, value: int) -> None:
        """Write a 4-byte value (two's complement for negatives)."""
        result, error = self._txrx(self._packet.write4ByteTxRx, dxl_id, address,
                                   int(value) & 0xFFFFFFFF)
        self._check(dxl_id, f"write {value} to address {address}", result, error)

    def read1(self, dxl_id: int, address: int) -> int:
        """Read one byte."""
        value, result, error = self._txrx(self._packet.read1ByteTxRx, dxl_id, address)
        self._check(dxl_id, f"read address {address}", result, error)
        return int(value)

    def read4(self, dxl_id: int, address: int, signed: bool = True) -> int:
        """Read a 4-byte value (signed by default)."""
        value, result, error = self._txrx(self._packet.read4ByteTxRx, dxl_id, address)
        self._check(dxl_id, f"read address {address}", result, error)
        value = int(value)
        return value - (1 << 32) if signed and value & 0x80000000 else value

    def ping(self, dxl_id: int) -> int:
        """Ping a servo; return its model number."""
        model, result, error = self._txrx(self._packet.ping, dxl_id)
        self._check(dxl_id, "ping", result, error)
        return int(model)

    def reboot(self, dxl_id: int) -> None:
        """Reboot a servo (clears a hardware error; torque off afterwards)."""
        result, error = self._txrx(self._packet.reboot, dxl_id)
        self._check(dxl_id, "reboot", result, error)

    def close(self) -> None:
        """Close the port."""
        if self._port.is_open:
            self._port.closePort()


class DynamixelServo:
    """One XL430-W250 in position control, in radians.

    Parameters
    ----------
    bus : DynamixelBus
    name : str
        ``"roll"`` or ``"knob"`` (error messages).
    config : ServoConfig
        ID, limits (rad) and the zero tick.
    configure : bool
        Check the model, set position-control mode and write the limits to registers 48/52
        (torque is switched off for that: these are EEPROM registers).
    """

    def __init__(self, bus: DynamixelBus, name: str, config: ServoConfig, *,
                 configure: bool = True) -> None:
        self.bus, self.name, self.config = bus, name, config
        self.id = config.id
        bus.names.setdefault(config.id, name)
        if configure:
            self.configure()

    @property
    def limits_rad(self) -> tuple[float, float]:
        """(min_rad, max_rad) allowed goals."""
        return self.config.min_rad, self.config.max_rad

    def rad_to_ticks(self, position_rad: float) -> int:
        """Servo ticks of an angle (rounded)."""
        return int(round(self.config.zero_ticks + position_rad / RAD_PER_TICK))

    def ticks_to_rad(self, ticks: int) -> float:
        """Angle of a tick count."""
        return (ticks - self.config.zero_ticks) * RAD_PER_TICK

    def configure(self) -> None:
        """Check the model number, select position control, write the position limits."""
        model = self.bus.ping(self.id)
        if model != XL430_MODEL_NUMBER:
            log.warning("servo '%s' (id %d): model number %d is not an XL430-W250 (%d)", self.name,
                        self.id, model, XL430_MODEL_NUMBER)
        self.torque_off()
        self.bus.write1(self.id, ADDR_OPERATING_MODE, POSITION_CONTROL_MODE)
        lo = max(0, math.ceil(self.config.zero_ticks + self.config.min_rad / RAD_PER_TICK - 1e-9))
        hi = min(XL430_TICKS_PER_REV - 1,
                 math.floor(self.config.zero_ticks + self.config.max_rad / RAD_PER_TICK + 1e-9))
        self.bus.write4(self.id, ADDR_MIN_POSITION_LIMIT, lo)
        self.bus.write4(self.id, ADDR_MAX_POSITION_LIMIT, hi)
        self._ticks_limits = (lo, hi)
        log.info("servo '%s' (id %d): limits %d..%d ticks (%.3f..%.3f rad)", self.name, self.id,
                 lo, hi, self.config.min_rad, self.config.max_rad)

    def torque_on(self) -> None:
        """Enable torque (the servo holds its goal)."""
        self.bus.write1(self.id, ADDR_TORQUE_ENABLE, 1)

    def torque_off(self) -> None:
        """Disable torque (the servo turns freely)."""
        self.bus.write1(self.id, ADDR_TORQUE_ENABLE, 0)

    @property
    def torque_enabled(self) -> bool:
        """Whether torque is on."""
        return bool(self.bus.read1(self.id, ADDR_TORQUE_ENABLE))

    @property
    def position_rad(self) -> float:
        """Present position in radians."""
        return self.ticks_to_rad(self.bus.read4(self.id, ADDR_PRESENT_POSITION))

    @property
    def goal_rad(self) -> float:
        """Goal position in radians."""
        return self.ticks_to_rad(self.bus.read4(self.id, ADDR_GOAL_POSITION))

    def hardware_error(self) -> int:
        """Hardware Error Status bits (0: none)."""
        return self.bus.read1(self.id, ADDR_HARDWARE_ERROR_STATUS)

    def set_goal_rad(self, position_rad: float) -> None:
        """Command a goal position in radians.

        Raises
        ------
        ServoLimitError
            The goal lies outside ``limits_rad`` (nothing is sent).
        ServoError
            The servo answered with an error or did not answer.
        """
        lo, hi = self.limits_rad
        if not (math.isfinite(position_rad) and lo - 1e-9 <= position_rad <= hi + 1e-9):
            raise ServoLimitError(f"servo '{self.name}' (id {self.id}): goal {position_rad!r} rad "
                                  f"is outside the limits [{lo:.4f}, {hi:.4f}] rad", self.name,
                                  self.id)
        self.bus.write4(self.id, ADDR_GOAL_POSITION, self.rad_to_ticks(position_rad))

    def move_to(self, position_rad: float, *, tol_rad: float = 0.01,
                timeout_s: float = 3.0) -> float:
        """Set the goal and wait until the present position is within ``tol_rad``; return it."""
        self.set_goal_rad(position_rad)
        deadline = time.monotonic() + timeout_s
        while True:
            pos = self.position_rad
            if abs(pos - position_rad) <= tol_rad:
                return pos
            if time.monotonic() > deadline:
                raise ServoError(f"servo '{self.name}' (id {self.id}): did not reach "
                                 f"{position_rad:.4f} "
                                 f"rad within {timeout_s} s (at {pos:.4f} rad)", self.name, self.id)
            time.sleep(0.01)


def open_servos(config: ServosConfig) -> tuple[DynamixelBus, dict[str, DynamixelServo]]:
    """Open the bus and both servos of ``config``: ``(bus, {"roll": ..., "knob": ...})``."""
    bus = DynamixelBus(config.port, config.baudrate,
                       names={config.roll.id: "roll", config.knob.id: "knob"})
    try:
        servos = {"roll": DynamixelServo(bus, "roll", config.roll),
                  "knob": DynamixelServo(bus, "knob", config.knob)}
    except BaseException:
        bus.close()
        raise
    return bus, servos
