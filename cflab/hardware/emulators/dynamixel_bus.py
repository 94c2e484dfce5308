"""An emulated Dynamixel bus: Protocol 2.0 on a pty (:func:`os.openpty`) for a few XL430-W250
control tables, parsing the real ``dynamixel_sdk``'s bytes (header, CRC-16, byte stuffing) and
replying with status packets; faults can set the hardware-error (alert) bit or answer with a
result error.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from dataclasses import dataclass, field

from cflab.hardware.emulators._pty import PtyDevice

log = logging.getLogger(__name__)

# ============================================================================================
# Dynamixel Protocol 2.0 on a pty

_CRC_TABLE: list[int] = []


def _crc_table() -> list[int]:
    # CRC-16 with polynomial 0x8005, MSB first, initial 0 (the table in ROBOTIS's SDK).
    if not _CRC_TABLE:
        for i in range(256):
            c = i << 8
            for _ in range(8):
                c = ((c << 1) ^ 0x8005) if c & 0x8000 else (c << 1)
            _CRC_TABLE.append(c & 0xFFFF)
    return _CRC_TABLE


def dxl_crc16(data: bytes | bytearray | list[int], crc: int = 0) -> int:
    """Dynamixel Protocol 2.0 CRC-16 (poly 0x8005, init 0, not reflected) of ``data``."""
    table = _crc_table()
    for b in data:
        crc = ((crc << 8) ^ table[((crc >> 8) ^ b) & 0xFF]) & 0xFFFF
    return crc


def _stuff(body: bytes) -> bytes:
    """Insert 0xFD after every FF FF FD in the instruction/parameter field."""
    out = bytearray()
    for b in body:
        out.append(b)
        if len(out) >= 3 and out[-3:] == b"\xff\xff\xfd":
            out.append(0xFD)
    return bytes(out)


def _unstuff(body: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(body):
        out.append(body[i])
        if (len(out) >= 3 and out[-3:] == b"\xff\xff\xfd" and i + 1 < len(body)
                and body[i + 1] == 0xFD):
            i += 1  # drop the stuffed byte
        i += 1
    return bytes(out)


INST_PING, INST_READ, INST_WRITE, INST_REBOOT = 0x01, 0x02, 0x03, 0x08
ERR_RESULT_FAIL, ERR_INSTRUCTION, ERR_CRC, ERR_DATA_RANGE, ERR_DATA_LENGTH, ERR_DATA_LIMIT, \
    ERR_ACCESS = range(1, 8)
ERRBIT_ALERT = 0x80

#: XL430-W250 control-table addresses (e-Manual), sizes in bytes.
ADDR_MODEL_NUMBER, ADDR_FIRMWARE, ADDR_ID, ADDR_BAUD, ADDR_OPERATING_MODE = 0, 6, 7, 8, 11
ADDR_MAX_POSITION_LIMIT, ADDR_MIN_POSITION_LIMIT = 48, 52
ADDR_TORQUE_ENABLE, ADDR_HARDWARE_ERROR_STATUS = 64, 70
ADDR_GOAL_POSITION, ADDR_MOVING, ADDR_PRESENT_POSITION = 116, 122, 132
XL430_MODEL_NUMBER = 1060
_TABLE_SIZE = 147
_READ_ONLY = set(range(0, 7)) | set(range(70, 71)) | set(range(120, 147))


@dataclass
class ServoFaults:
    """Faults of one emulated servo.

    Attributes
    ----------
    hardware_error : int
        Hardware Error Status bits (70): bit 0 input voltage, 2 overheating, 3 motor encoder,
        4 electrical shock, 5 overload. Non-zero sets the alert bit (0x80) of every status
        packet and, as on the real servo, turns the torque off.
    result_error : int
        Answer the next instructions with this error number (1…7) instead of executing them.
    result_error_count : int
        How many instructions ``result_error`` affects (−1: all).
    mute : bool
        Never answer (a servo that is unplugged or has another ID/baud rate).
    """

    hardware_error: int = 0
    result_error: int = 0
    result_error_count: int = -1
    mute: bool = False


@dataclass
class _Servo:
    table: bytearray
    faults: ServoFaults = field(default_factory=ServoFaults)
    position: float = 2048.0
    t_last: float = field(default_factory=time.monotonic)


class EmulatedDynamixel(PtyDevice):
    """XL430-W250 servos answering Dynamixel Protocol 2.0 on a pty, in a thread.

    Parameters
    ----------
    ids : iterable of int
        IDs of the servos on the bus.
    speed_ticks_s : float or dict
        Speed at which the present position follows the goal (torque on), ticks per second
        (the XL430 does about 57 rpm no-load: ~3900 ticks/s; default a gentler 2000); a dict
        gives each ID its own.

    Attributes
    ----------
    port : str
        The pty's slave path: give it to ``dynamixel_sdk.PortHandler``.
    servos : dict
        ID → state (``.table`` the control table, ``.faults`` a :class:`ServoFaults`).
    packets : list of (id, instruction, params)
        Every valid instruction packet received.
    """

    def __init__(self, ids=(1, 2), *, speed_ticks_s: float | dict = 2000.0) -> None:
        ids = tuple(ids)
        self.speed_ticks_s = ({int(i): float(speed_ticks_s[i]) for i in ids}
                              if isinstance(speed_ticks_s, dict)
                              else dict.fromkeys(ids, float(speed_ticks_s)))
        self.servos: dict[int, _Servo] = {}
        for i in ids:
            t = bytearray(_TABLE_SIZE)
            t[ADDR_MODEL_NUMBER:ADDR_MODEL_NUMBER + 2] = XL430_MODEL_NUMBER.to_bytes(2, "little")
            t[ADDR_FIRMWARE] = 46
            t[ADDR_ID] = i
            t[ADDR_BAUD] = 1  # 57600
            t[ADDR_OPERATING_MODE] = 3  # position control
            t[ADDR_MAX_POSITION_LIMIT:ADDR_MAX_POSITION_LIMIT + 4] = (4095).to_bytes(4, "little")
            t[ADDR_MIN_POSITION_LIMIT:ADDR_MIN_POSITION_LIMIT + 4] = (0).to_bytes(4, "little")
            t[ADDR_GOAL_POSITION:ADDR_GOAL_POSITION + 4] = (2048).to_bytes(4, "little")
            self.servos[i] = _Servo(t)
        self.packets: list[tuple[int, int, bytes]] = []
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        tty.setraw(self._master)
        self.port = os.ttyname(self._slave)
        self._buf = bytearray()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="EmulatedDynamixel", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ public helpers
    def faults(self, dxl_id: int) -> ServoFaults:
        """The :class:`ServoFaults` of servo ``dxl_id``."""
        return self.servos[dxl_id].faults

    def value(self, dxl_id: int, address: int, size: int, signed: bool = False) -> int:
        """Read ``size`` bytes of servo ``dxl_id``'s control table (little-endian)."""
        with self._lock:
            self._simulate(time.monotonic())
            t = self.servos[dxl_id].table
            return int.from_bytes(t[address:address + size], "little", signed=signed)

    # ------------------------------------------------------------------ simulation
    def _simulate(self, now: float) -> None:
        for i, s in self.servos.items():
            dt, s.t_last = now - s.t_last, now
            t = s.table
            if s.faults.hardware_error:
                t[ADDR_HARDWARE_ERROR_STATUS] = s.faults.hardware_error & 0xFF
                t[ADDR_TORQUE_ENABLE] = 0
            goal = int.from_bytes(t[ADDR_GOAL_POSITION:ADDR_GOAL_POSITION + 4], "little",
                                  signed=True)
            if t[ADDR_TORQUE_ENABLE]:
                step = self.speed_ticks_s[i] * dt
                s.position += max(-step, min(step, goal - s.position))
            pos = int(round(s.position))
            t[ADDR_PRESENT_POSITION:ADDR_PRESENT_POSITION + 4] = pos.to_bytes(
                4, "little", signed=True)
            t[ADDR_MOVING] = int(t[ADDR_TORQUE_ENABLE] and abs(goal - s.position) > 0.5)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._master], [], [], 0.05)
                data = os.read(self._master, 4096) if ready else b""
            except OSError:
                return
            if data:
                with self._lock:
                    self._buf += data
                    self._parse()

    def _parse(self) -> None:
        buf = self._buf
        while True:
            i = buf.find(b"\xff\xff\xfd\x00")
            if i < 0:
                del buf[:max(0, len(buf) - 3)]
                return
            del buf[:i]
            if len(buf) < 7:
                return
            length = buf[5] | buf[6] << 8
            if length < 3 or length > 1024:
                del buf[:1]
                continue
            if len(buf) < 7 + length:
                return
            packet = bytes(buf[:7 + length])
            del buf[:7 + length]
            crc = packet[-2] | packet[-1] << 8
            if dxl_crc16(packet[:-2]) != crc:
                dxl_id = packet[4]
                log.debug("emulated dynamixel: CRC error in packet for id %d", dxl_id)
                if dxl_id in self.servos:
                    self._status(dxl_id, ERR_CRC)
                continue
            body = _unstuff(packet[7:-2])
            self._instruction(packet[4], body[0], body[1:])

    def _status(self, dxl_id: int, error: int, params: bytes = b"") -> None:
        s = self.servos[dxl_id]
        if s.faults.mute:
            return
        if s.table[ADDR_HARDWARE_ERROR_STATUS]:
            error |= ERRBIT_ALERT
        body = _stuff(bytes([0x55, error]) + params)
        head = bytes([0xFF, 0xFF, 0xFD, 0x00, dxl_id]) + (len(body) + 2).to_bytes(2, "little")
        pkt = head + body
        crc = dxl_crc16(pkt)
        try:
            os.write(self._master, pkt + bytes([crc & 0xFF, crc >> 8]))
        except OSError:
            pass

    def _instruction(self, dxl_id: int, inst: int, params: bytes) -> None:
        if dxl_id not in self.servos:
            return  # broadcast and absent IDs: no answer (broadcast ping is not emulated)
        s = self.servos[dxl_id]
        self.packets.append((dxl_id, inst, params))
        self._simulate(time.monotonic())
        f = s.faults
        if f.result_error and f.result_error_count != 0:
            if f.result_error_count > 0:
                f.result_error_count -= 1
            self._status(dxl_id, f.result_error)
            return
        t = s.table
        if inst == INST_PING:
            self._status(dxl_id, 0, bytes(t[0:3]))
        elif inst == INST_READ:
            if len(params) != 4:
                self._status(dxl_id, ERR_DATA_LENGTH)
                return
            addr, n = params[0] | params[1] << 8, params[2] | params[3] << 8
            if addr + n > _TABLE_SIZE:
                self._status(dxl_id, ERR_ACCESS)
                return
            self._status(dxl_id, 0, bytes(t[addr:addr + n]))
        elif inst == INST_WRITE:
            if len(params) < 3:
                self._status(dxl_id, ERR_DATA_LENGTH)
                return
            addr, data = params[0] | params[1] << 8, params[2:]
            span = set(range(addr, addr + len(data)))
            if addr + len(data) > _TABLE_SIZE or span & _READ_ONLY:
                self._status(dxl_id, ERR_ACCESS)
                return
            if addr < ADDR_TORQUE_ENABLE and t[ADDR_TORQUE_ENABLE]:
                self._status(dxl_id, ERR_ACCESS)  # EEPROM area is locked while torque is on
                return
            if addr == ADDR_TORQUE_ENABLE and data[0] not in (0, 1):
                self._status(dxl_id, ERR_DATA_RANGE)
                return
            if addr == ADDR_TORQUE_ENABLE and data[0] == 1 and t[ADDR_HARDWARE_ERROR_STATUS]:
                self._status(dxl_id, ERR_RESULT_FAIL)
                return
            if addr == ADDR_GOAL_POSITION and len(data) == 4:
                goal = int.from_bytes(data, "little", signed=True)
                lo = int.from_bytes(t[ADDR_MIN_POSITION_LIMIT:ADDR_MIN_POSITION_LIMIT + 4],
                                    "little")
                hi = int.from_bytes(t[ADDR_MAX_POSITION_LIMIT:ADDR_MAX_POSITION_LIMIT + 4],
                                    "little")
                if not lo <= goal <= hi:
                    self._status(dxl_id, ERR_DATA_LIMIT)
                    return
            t[addr:addr + len(data)] = data
            self._status(dxl_id, 0)
        elif inst == INST_REBOOT:
            t[ADDR_TORQUE_ENABLE] = 0
            t[ADDR_HARDWARE_ERROR_STATUS] = 0
            f.hardware_error = 0
            self._status(dxl_id, 0)
        else:
            self._status(dxl_id, ERR_INSTRUCTION)
