"""The cflab UNO line protocol: framing, CRC-8, codes and argument rules (see firmware/PROTOCOL.md).

This module is the Python twin of ``firmware/cflab_uno/cflab_uno.ino``: the host driver
(:mod:`cflab.hardware.serial_link`) builds requests and parses replies with it, and the emulated
board (:mod:`cflab.hardware.emulators.uno`) parses requests with exactly the firmware's rules.
Every constant mirrors ``firmware/cflab_uno/cflab_protocol.h``.

A line is ``<payload> *<HH>\\n`` where ``HH`` is the CRC-8 (poly 0x07, init 0, CRC-8/SMBUS) of the
payload bytes in upper-case hex (lower case is rejected). A request payload is
``<seq> <CMD> [args...]``, a reply payload ``<seq> OK [values...]`` or
``<seq> ERR <code> <NAME>``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from enum import IntEnum

from cflab.config.hardware_section import WATCHDOG_MS, WATCHDOG_RANGE_MS
from cflab.exceptions import ReplyParseError, RequestError

__all__ = [
    "PROTOCOL_VERSION",
    "LINE_MAX",
    "SEQ_MAX",
    "ErrorCode",
    "COMMAND_ARITY",
    "crc8",
    "frame",
    "encode_request",
    "Request",
    "Reply",
    "RequestError",
    "ReplyParseError",
    "parse_request",
    "parse_reply",
    "guess_seq",
    "check_args",
]

PROTOCOL_VERSION = 1
LINE_MAX = 63  # bytes before the '\n' (a '\r' counts)
MAX_TOKENS = 8
SEQ_MAX = 65535
INT_ABS_MAX = 9_999_999
LIMIT_ABS_MAX = 1_000_000
STEP_RATE_MIN_HZ, STEP_RATE_MAX_HZ = 1, 5000
SETTLE_MAX_MS = 10_000
WATCHDOG_MIN_MS, WATCHDOG_MAX_MS = WATCHDOG_RANGE_MS
PWM_MAX = 255
#: PING flag bits: stage moving, heartbeat on, watchdog tripped, unconfigured (no CFG since the
#: last reset: the firmware sets it at every reset, a valid CFG clears it).
FLAG_MOVING, FLAG_HEARTBEAT, FLAG_WATCHDOG, FLAG_UNCONFIGURED = 1, 2, 4, 8
PING_FLAGS_MAX = 15
HB_AMP_MAX_STEPS = 4000
HB_RATE_MAX_MHZ = 5000
HB_PEAK_RATE_MAX_HZ = 4000  # 2*pi*amplitude*rate, steps/s
DEFAULT_MIN_STEPS, DEFAULT_MAX_STEPS = -1000, 8000
DEFAULT_STEP_RATE_HZ, DEFAULT_SETTLE_MS = 800, 50
DEFAULT_WATCHDOG_MS = WATCHDOG_MS


class ErrorCode(IntEnum):
    """Error codes of ``ERR`` replies (``cflab_protocol.h``)."""

    CRC = 1  #: checksum mismatch (the line was corrupted)
    SYNTAX = 2  #: malformed line: framing, tokens, numbers, argument count
    UNKNOWN = 3  #: unknown command word
    RANGE = 4  #: an argument outside its range
    OVERFLOW = 5  #: line longer than :data:`LINE_MAX`
    LIMIT = 6  #: a stage move would leave the travel limits; nothing moved
    BUSY = 7  #: the stage is moving
    SEQ = 8  #: a sequence number re-used with a different line


#: Number of arguments of each command.
COMMAND_ARITY = {"HELLO": 0, "CFG": 5, "MOVE": 1, "PWM": 1, "STOP": 0, "HB": 2, "HBSTOP": 0,
                 "PING": 0, "ZERO": 0}

_INT_RE = re.compile(rb"(?:0|-?[1-9][0-9]{0,6})\Z")
_HEX = b"0123456789ABCDEF"  # upper case only: a flipped case bit is an error


def crc8(data: bytes) -> int:
    """CRC-8/SMBUS (polynomial 0x07, init 0, no reflection, no final XOR) of ``data``."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x07) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc


def frame(payload: bytes) -> bytes:
    """Append ``" *HH\\n"`` (the CRC-8 of ``payload`` in upper-case hex) to ``payload``."""
    return payload + b" *%02X\n" % crc8(payload)


def encode_request(seq: int, cmd: str, *args: int) -> bytes:
    """Build a request line; raises :class:`ValueError` on a bad sequence number or command."""
    if not isinstance(seq, int) or not 1 <= seq <= SEQ_MAX:
        raise ValueError(f"seq must be an integer in [1, {SEQ_MAX}], got {seq!r}")
    if COMMAND_ARITY.get(cmd) != len(args):
        raise ValueError(f"{cmd!r} takes {COMMAND_ARITY.get(cmd)} arguments, got {len(args)}")
    for a in args:
        if isinstance(a, bool) or not isinstance(a, int) or abs(a) > INT_ABS_MAX:
            raise ValueError(f"{cmd} argument must be an integer with |v| <= {INT_ABS_MAX}, "
                             f"got {a!r}")
    line = frame(" ".join([str(seq), cmd, *map(str, args)]).encode("ascii"))
    if len(line) - 1 > LINE_MAX:
        raise ValueError(f"request {line!r} is longer than {LINE_MAX} bytes")
    return line


def _parse_int(tok: bytes) -> int | None:
    return int(tok) if _INT_RE.match(tok) else None


def guess_seq(line: bytes) -> int:
    """The firmware's best-effort sequence number of an unverified line (0 if none).

    Its leading 1 to 5 digits (no leading zero) when followed by a space and <= :data:`SEQ_MAX`.
    """
    i = 0
    while i < len(line) and i < 6 and 0x30 <= line[i] <= 0x39:
        i += 1
    if i == 0 or i >= len(line) or line[i] != 0x20 or line[0] == 0x30:
        return 0
    v = int(line[:i])
    return v if v <= SEQ_MAX else 0


@dataclass(frozen=True)
class Request:
    """A request that passed framing, checksum and token checks.

    ``args`` is ``None`` when the command word is known but the arguments are not canonical
    integers in the right number (the firmware then answers ``SYNTAX`` under this ``seq``);
    ``cmd`` may be unknown (answered ``UNKNOWN``). ``crc`` and ``length`` identify the line for
    duplicate detection.
    """

    seq: int
    cmd: str
    args: tuple[int, ...] | None
    crc: int
    length: int


def parse_request(line: bytes) -> Request | None:
    """Parse one request line (without its ``'\\n'``) exactly like the firmware.

    Returns ``None`` for a blank line (ignored), a :class:`Request` when framing, checksum and
    sequence number are valid, and raises :class:`RequestError` (``SYNTAX`` or ``CRC``) otherwise.
    Lines longer than :data:`LINE_MAX` are the caller's business (``OVERFLOW``).
    """
    if line.endswith(b"\r"):
        line = line[:-1]
    if not line:
        return None
    gseq = guess_seq(line)
    n = len(line)
    if n < 4 or line[-4:-2] != b" *" or line[-2] not in _HEX or line[-1] not in _HEX:
        raise RequestError(ErrorCode.SYNTAX, gseq, f"no ' *HH' checksum at the end of {line!r}")
    payload = line[:-4]
    crc = crc8(payload)
    if crc != int(line[-2:], 16):
        raise RequestError(ErrorCode.CRC, gseq, f"checksum {line[-2:]!r} != {crc:02X}")
    toks = payload.split(b" ")
    ok = (bool(payload) and len(toks) <= MAX_TOKENS and all(toks)
          and all(0x21 <= c <= 0x7E for c in payload.replace(b" ", b"")))
    seq = _parse_int(toks[0]) if ok else None
    if not ok or len(toks) < 2 or seq is None or not 1 <= seq <= SEQ_MAX:
        raise RequestError(ErrorCode.SYNTAX, gseq, f"bad tokens or sequence number in {payload!r}")
    cmd = toks[1].decode("ascii")
    args: tuple[int, ...] | None = None
    if cmd in COMMAND_ARITY and len(toks) - 2 == COMMAND_ARITY[cmd]:
        vals = [_parse_int(t) for t in toks[2:]]
        if all(v is not None for v in vals):
            args = tuple(vals)  # type: ignore[arg-type]
    return Request(seq, cmd, args, crc, len(payload))


def check_args(cmd: str, args: tuple[int, ...], *, position_steps: int = 0,
               limits_steps: tuple[int, int] = (DEFAULT_MIN_STEPS, DEFAULT_MAX_STEPS),
               moving: bool = False) -> ErrorCode | None:
    """The firmware's semantic checks of a decoded command: ``None`` if it may execute.

    Parameters
    ----------
    cmd : str
        Command word (known).
    args : tuple of int
        Its arguments.
    position_steps : int
        Current stage position in micro-steps.
    limits_steps : (int, int)
        Current travel limits in micro-steps.
    moving : bool
        Whether a stage move is in progress.
    """
    lo, hi = limits_steps
    if cmd == "CFG":
        mn, mx, rate, settle, wd = args
        if not (-LIMIT_ABS_MAX <= mn <= 0 <= mx <= LIMIT_ABS_MAX and mn < mx
                and STEP_RATE_MIN_HZ <= rate <= STEP_RATE_MAX_HZ and 0 <= settle <= SETTLE_MAX_MS
                and WATCHDOG_MIN_MS <= wd <= WATCHDOG_MAX_MS and mn <= position_steps <= mx):
            return ErrorCode.RANGE
        return ErrorCode.BUSY if moving else None
    if cmd == "MOVE":
        (n,) = args
        if abs(n) > LIMIT_ABS_MAX:
            return ErrorCode.RANGE
        if moving:
            return ErrorCode.BUSY
        return ErrorCode.LIMIT if not lo <= position_steps + n <= hi else None
    if cmd == "PWM":
        return ErrorCode.RANGE if abs(args[0]) > PWM_MAX else None
    if cmd == "HB":
        amp, rate = args
        # same float32 comparison as the firmware, with a margin that never matters for ints
        if (not 1 <= amp <= HB_AMP_MAX_STEPS or not 1 <= rate <= HB_RATE_MAX_MHZ
                or amp * rate * 6.2831853 > HB_PEAK_RATE_MAX_HZ * 1000.0):
            return ErrorCode.RANGE
        return None
    if cmd == "ZERO":
        return ErrorCode.BUSY if moving else None
    return None


@dataclass(frozen=True)
class Reply:
    """A parsed reply line.

    Attributes
    ----------
    seq : int
        Sequence number it answers (0: the firmware could not read one).
    ok : bool
        ``OK`` or ``ERR``.
    values : tuple of str
        Fields after ``OK``.
    code : ErrorCode or int or None
        Error code of an ``ERR`` reply.
    """

    seq: int
    ok: bool
    values: tuple[str, ...] = ()
    code: int | None = None

    def ints(self) -> tuple[int, ...]:
        """``values`` as integers (raises :class:`ReplyParseError` if one is not)."""
        try:
            return tuple(int(v) for v in self.values)
        except ValueError as exc:
            raise ReplyParseError(f"non-integer value in reply {self!r}") from exc


_REPLY_RE = re.compile(rb"(0|[1-9][0-9]{0,4}) (OK(?: [!-~]+)*|ERR ([1-9][0-9]{0,2}) [A-Z?]+)\Z")


def parse_reply(line: bytes) -> Reply:
    """Parse one reply line (with or without its ``'\\n'``); raise :class:`ReplyParseError`.

    Checks the framing, the CRC and the grammar; never raises anything else, whatever the bytes.
    """
    if not isinstance(line, (bytes, bytearray)):
        raise ReplyParseError(f"reply must be bytes, got {type(line).__name__}")
    line = bytes(line)
    if line.endswith(b"\n"):
        line = line[:-1]
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) < 5 or line[-4:-2] != b" *" or line[-2] not in _HEX or line[-1] not in _HEX:
        raise ReplyParseError(f"reply {line!r} has no ' *HH' checksum")
    payload = line[:-4]
    if crc8(payload) != int(line[-2:], 16):
        raise ReplyParseError(f"reply {line!r} fails its checksum")
    m = _REPLY_RE.match(payload)
    if not m:
        raise ReplyParseError(f"reply {line!r} is not '<seq> OK ...' or '<seq> ERR <code> <name>'")
    seq = int(m.group(1))
    if seq > SEQ_MAX:
        raise ReplyParseError(f"reply {line!r}: sequence number out of range")
    if m.group(3) is not None:
        code = int(m.group(3))
        try:
            code = ErrorCode(code)
        except ValueError:
            pass
        return Reply(seq, False, (), code)
    words = m.group(2).split(b" ")[1:]
    return Reply(seq, True, tuple(w.decode("ascii") for w in words), None)


def heartbeat_ok(amplitude_steps: int, rate_mHz: int) -> bool:
    """Whether the firmware accepts ``HB amplitude_steps rate_mHz``."""
    return (1 <= amplitude_steps <= HB_AMP_MAX_STEPS and 1 <= rate_mHz <= HB_RATE_MAX_MHZ
            and 2 * math.pi * amplitude_steps * rate_mHz / 1000.0 <= HB_PEAK_RATE_MAX_HZ)
