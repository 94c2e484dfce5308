"""A pure-Python stand-in for the cflab UNO firmware, served on a pseudo-terminal.

:class:`EmulatedBoard` opens a pty pair (:func:`os.openpty`) and answers the line protocol of
``firmware/PROTOCOL.md`` from a background thread with the firmware's parser rules
(:mod:`cflab.hardware.uno_protocol`), codes, duplicate-sequence cache, motor watchdog and a
simulated stage (moves take ``|n| / step_rate_hz`` plus the settle delay of wall-clock time).
Point a
:class:`cflab.hardware.serial_link.SerialLink` at :attr:`EmulatedBoard.port` to get a virtual
bench without hardware; the optional callbacks let a digital twin follow the stage and motor.

For driver tests, :class:`BoardFaults` injects link faults (dropped, corrupted, delayed or
mis-numbered replies, a different protocol version, a silent board).
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
from dataclasses import dataclass
from typing import Callable

from cflab.hardware import uno_protocol as P
from cflab.hardware.emulators._pty import PtyDevice
from cflab.hardware.uno_protocol import ErrorCode

__all__ = ["EmulatedBoard", "BoardFaults"]

log = logging.getLogger(__name__)


@dataclass
class BoardFaults:
    """Link faults to inject; counters decrease as replies are affected.

    Attributes
    ----------
    drop_replies : int
        Swallow this many upcoming replies (the request is still executed).
    corrupt_replies : int
        Flip a bit in this many upcoming replies (after the CRC was computed).
    wrong_seq_replies : int
        Send this many upcoming replies first with a stale sequence number, then the right one.
    delay_s : float
        Wait this long before every reply, in seconds.
    mute : bool
        Read and execute requests but never answer (a dead link).
    version : int or None
        Protocol version to announce in ``HELLO`` (``None``: the real one).
    forge_replies : int
        Replace the values of this many upcoming ``OK`` replies by ``forge_values`` (well
        formed, correct CRC and sequence number: a board or link that lies).
    forge_values : bytes
        The forged values, e.g. ``b"99999"``.
    """

    drop_replies: int = 0
    corrupt_replies: int = 0
    wrong_seq_replies: int = 0
    delay_s: float = 0.0
    mute: bool = False
    version: int | None = None
    forge_replies: int = 0
    forge_values: bytes = b""


class EmulatedBoard(PtyDevice):
    """The firmware's behaviour on a pty, in a thread.

    Parameters
    ----------
    on_move : callable(int) or None
        Called with the new stage position (micro-steps) when a move has finished, before its
        acknowledge is sent.
    on_pwm : callable(int) or None
        Called with the signed PWM duty (−255…255) whenever it changes (also by the watchdog).
    heartbeat_on : callable(int, int) or None
        Called with ``(amplitude_steps, rate_mHz)`` on ``HB`` and ``(0, 0)`` on ``HBSTOP``.

    Attributes
    ----------
    port : str
        Path of the pty's slave side, for :class:`serial.Serial`.
    faults : BoardFaults
        Link faults to inject (tests).
    stage_pulses : int
        STEP pulses emitted so far (all moves).
    executed : list of (int, str, tuple)
        ``(seq, cmd, args)`` of every executed command, in order.
    errors : list of (int, ErrorCode)
        ``(seq, code)`` of every error reply.
    """

    def __init__(self, *, on_move: Callable[[int], None] | None = None,
                 on_pwm: Callable[[int], None] | None = None,
                 heartbeat_on: Callable[[int, int], None] | None = None) -> None:
        self.on_move, self.on_pwm, self.heartbeat_on = on_move, on_pwm, heartbeat_on
        self.faults = BoardFaults()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        # configuration (CFG)
        self.limits_steps = (P.DEFAULT_MIN_STEPS, P.DEFAULT_MAX_STEPS)
        self.step_rate_hz = P.DEFAULT_STEP_RATE_HZ
        self.settle_ms = P.DEFAULT_SETTLE_MS
        self.watchdog_ms = P.DEFAULT_WATCHDOG_MS
        # state
        self._pos = 0
        self._move: tuple[int, int, float, int] | None = None  # (seq, n, t_start, start_pos)
        self._move_ident: tuple[int, int, int] | None = None
        self.pwm = 0
        self.watchdog_tripped = False
        self.heartbeat: tuple[int, int] | None = None
        self.stage_pulses = 0
        self.executed: list[tuple[int, str, tuple]] = []
        self.errors: list[tuple[int, ErrorCode]] = []
        self._last_valid = time.monotonic()
        self._last: tuple[int, int, int] | None = None  # (seq, crc, length)
        self._last_reply: bytes | None = None
        self._buf = bytearray()
        self._overflow = False
        self._unplug = threading.Event()
        self.unplugged = False
        self._boot_until = 0.0
        self.unconfigured = True  # PING flag bit 3: no CFG since the last reset
        self.resets = 0
        self._pos_lost_steps = 0  # stage travel the position counter lost in resets
        self._thread = threading.Thread(target=self._run, name="EmulatedBoard", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ public state
    @property
    def position_steps(self) -> int:
        """Stage position in micro-steps (intermediate during a move)."""
        with self._lock:
            return self._position(time.monotonic())

    @property
    def physical_position_steps(self) -> int:
        """Where the stage really is, in micro-steps: :attr:`position_steps` plus the counts a
        firmware reset lost (the counter restarts at 0, the stage does not move)."""
        with self._lock:
            return self._position(time.monotonic()) + self._pos_lost_steps

    # ------------------------------------------------------------------ faults
    def unplug(self) -> None:
        """The USB cable is pulled: the host's port fails (both pty ends close); the firmware
        keeps running on its own supply, so its watchdog stops a running motor."""
        self._unplug.set()
        deadline = time.monotonic() + 1.0
        while not self.unplugged and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.005)

    def reset(self, boot_s: float = 0.0) -> None:
        """A firmware reset (brown-out, reset pin): outputs low at once (duty 0, heartbeat and
        any move stopped), configuration and sequence cache back to power-on defaults, position
        counter 0; bytes arriving in the first ``boot_s`` seconds (the bootloader's wait) are
        lost."""
        with self._lock:
            now = time.monotonic()
            self._pos_lost_steps += self._position(now)
            self._pos, self._move, self._move_ident = 0, None, None
            self._set_pwm(0)
            if self.heartbeat is not None and self.heartbeat_on is not None:
                self.heartbeat_on(0, 0)
            self.heartbeat = None
            self.limits_steps = (P.DEFAULT_MIN_STEPS, P.DEFAULT_MAX_STEPS)
            self.step_rate_hz = P.DEFAULT_STEP_RATE_HZ
            self.settle_ms = P.DEFAULT_SETTLE_MS
            self.watchdog_ms = P.DEFAULT_WATCHDOG_MS
            self.watchdog_tripped = False
            self._last, self._last_reply = None, None
            self._buf.clear()
            self._overflow = False
            self._last_valid = now
            self._boot_until = now + float(boot_s)
            self.unconfigured = True
            self.resets += 1
        log.info("emulated board: firmware reset (boot %.2f s)", boot_s)

    @property
    def moving(self) -> bool:
        """Whether a move (or its settle delay) is in progress."""
        with self._lock:
            return self._move is not None

    # ------------------------------------------------------------------ simulation
    def _position(self, now: float) -> int:
        if self._move is None:
            return self._pos
        _, n, t0, start = self._move
        done = min(abs(n), int((now - t0) * self.step_rate_hz))
        return start + (done if n > 0 else -done)

    def _move_end_s(self) -> float:
        _, n, t0, _ = self._move
        return t0 + abs(n) / self.step_rate_hz + self.settle_ms / 1000.0

    def _set_pwm(self, pwm: int) -> None:
        if pwm != self.pwm:
            self.pwm = pwm
            if self.on_pwm is not None:
                self.on_pwm(pwm)

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._unplug.is_set() and not self.unplugged:
                for fd in (self._master, self._slave):
                    try:
                        os.close(fd)
                    except OSError:
                        pass
                self._master = self._slave = -1
                self.unplugged = True
                log.info("emulated board: unplugged (the firmware keeps running)")
            if self.unplugged:  # no link: only the firmware's own timers run
                time.sleep(0.002)
                with self._lock:
                    self._service(time.monotonic())
                continue
            now = time.monotonic()
            with self._lock:
                deadlines = [now + 0.05]
                if self._move is not None:
                    deadlines.append(self._move_end_s())
                if self.pwm:
                    deadlines.append(self._last_valid + self.watchdog_ms / 1000.0)
            timeout = max(0.0, min(deadlines) - now)
            try:
                ready, _, _ = select.select([self._master], [], [], timeout)
                data = os.read(self._master, 4096) if ready else b""
            except OSError:
                if self._unplug.is_set():
                    continue
                return
            with self._lock:
                if time.monotonic() >= self._boot_until:
                    for b in data:
                        self._byte(b)
                self._service(time.monotonic())

    def _service(self, now: float) -> None:
        if self._move is not None and now >= self._move_end_s():
            seq, n, _, start = self._move
            self._pos = start + n
            self.stage_pulses += abs(n)
            self._move = None
            if self.on_move is not None:
                self.on_move(self._pos)
            current = self._last is not None and self._last[0] == seq
            self._send(P.frame(b"%d OK %d" % (seq, self._pos)), cache=current)
        if self.pwm and now - self._last_valid >= self.watchdog_ms / 1000.0:
            log.debug("emulated board: watchdog stops the motor")
            self._set_pwm(0)
            self.watchdog_tripped = True

    def _byte(self, b: int) -> None:
        if b == 0x0A:
            line, over = bytes(self._buf), self._overflow
            self._buf.clear()
            self._overflow = False
            if over:
                self._error(P.guess_seq(line), ErrorCode.OVERFLOW, cache=False)
            else:
                self._line(line)
        elif len(self._buf) < P.LINE_MAX:
            self._buf.append(b)
        else:
            self._overflow = True

    # ------------------------------------------------------------------ replies
    def _send(self, line: bytes, cache: bool) -> None:
        if cache:
            self._last_reply = line
        f = self.faults
        if f.mute:
            return
        if f.drop_replies > 0:
            f.drop_replies -= 1
            return
        if f.delay_s:
            time.sleep(f.delay_s)
        if f.forge_replies > 0 and b" OK" in line:
            f.forge_replies -= 1
            seq = line.split(b" ", 1)[0]
            line = P.frame(b"%s OK %s" % (seq, f.forge_values))
        if f.wrong_seq_replies > 0:
            f.wrong_seq_replies -= 1
            seq, rest = line.split(b" ", 1)
            stale = int(seq) - 1 if int(seq) > 1 else P.SEQ_MAX
            self._write(P.frame(b"%d %s" % (stale, rest.rsplit(b" *", 1)[0])))
        if f.corrupt_replies > 0:
            f.corrupt_replies -= 1
            line = bytearray(line)
            line[len(line) // 2] ^= 0x04
            line = bytes(line)
        self._write(line)

    def _write(self, data: bytes) -> None:
        try:
            os.write(self._master, data)
        except OSError:
            pass

    def _error(self, seq: int, code: ErrorCode, cache: bool) -> None:
        self.errors.append((seq, code))
        self._send(P.frame(b"%d ERR %d %s" % (seq, code, code.name.encode())), cache)

    def _ok(self, seq: int, *values) -> None:
        self._last_valid = time.monotonic()
        words = b"".join(b" " + str(v).encode() for v in values)
        self._send(P.frame(b"%d OK%s" % (seq, words)), cache=True)

    # ------------------------------------------------------------------ requests
    def _line(self, line: bytes) -> None:
        try:
            req = P.parse_request(line)
        except P.RequestError as exc:
            self._error(exc.seq, exc.code, cache=False)
            return
        if req is None:
            return
        ident = (req.seq, req.crc, req.length)
        if self._move is not None and ident == self._move_ident:
            self._last_valid = time.monotonic()  # retry of the running MOVE: one reply, later
            return
        if self._last is not None and req.seq == self._last[0] and req.cmd != "HELLO":
            if ident == self._last:
                self._last_valid = time.monotonic()
                if self._last_reply is not None:
                    self._send(self._last_reply, cache=False)
            else:
                self._error(req.seq, ErrorCode.SEQ, cache=False)
            return
        self._last = ident
        self._last_reply = None
        self._execute(req)

    def _execute(self, req: P.Request) -> None:
        seq, cmd, args = req.seq, req.cmd, req.args
        if cmd not in P.COMMAND_ARITY:
            self._error(seq, ErrorCode.UNKNOWN, cache=True)
            return
        if args is None:
            self._error(seq, ErrorCode.SYNTAX, cache=True)
            return
        now = time.monotonic()
        pos = self._position(now)
        code = P.check_args(cmd, args, position_steps=pos, limits_steps=self.limits_steps,
                            moving=self._move is not None)
        if code is not None:
            self._error(seq, code, cache=True)
            return
        self.executed.append((seq, cmd, args))
        if cmd == "HELLO":
            version = P.PROTOCOL_VERSION if self.faults.version is None else self.faults.version
            self._ok(seq, "CFLAB", version, pos, *self.limits_steps, self.step_rate_hz,
                     self.settle_ms, self.watchdog_ms)
        elif cmd == "CFG":
            mn, mx, self.step_rate_hz, self.settle_ms, self.watchdog_ms = args
            self.limits_steps = (mn, mx)
            self.unconfigured = False
            self._ok(seq)
        elif cmd == "MOVE":
            self._last_valid = now
            self._move = (seq, args[0], now, pos)
            self._move_ident = (seq, req.crc, req.length)
        elif cmd == "PWM":
            self._set_pwm(args[0])
            self.watchdog_tripped = False
            self._ok(seq, self.pwm)
        elif cmd == "STOP":
            self._set_pwm(0)
            self._ok(seq, 0)
        elif cmd == "HB":
            self.heartbeat = args
            if self.heartbeat_on is not None:
                self.heartbeat_on(*args)
            self._ok(seq)
        elif cmd == "HBSTOP":
            self.heartbeat = None
            if self.heartbeat_on is not None:
                self.heartbeat_on(0, 0)
            self._ok(seq)
        elif cmd == "PING":
            flags = (self._move is not None) | (self.heartbeat is not None) << 1 | \
                self.watchdog_tripped << 2 | self.unconfigured << 3
            self._ok(seq, pos, self.pwm, flags)
        elif cmd == "ZERO":
            self._pos = 0
            self._ok(seq, 0)

