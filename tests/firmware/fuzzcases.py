"""Seeded fuzz cases for the request parser, with the reference model's expected replies.

Each case is one or more lines (bytes ending in ``\\n``) that must all be *rejected*: the model
(:mod:`cflab.hardware.uno_protocol`, the same rules as the firmware) gives the ``(seq, code)``
of every error reply the board must send. Cases the model would execute are re-drawn, so a
correct board
never actuates anything while it is fed these.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from cflab.hardware import uno_protocol as P
from cflab.hardware.uno_protocol import ErrorCode

KINDS = ("bitflip", "truncate", "garbage", "overlong", "framed", "edit", "crcdigit", "multi")


@dataclass
class ModelState:
    """What the model needs of the board: last verified seq, stage position and limits."""

    last_seq: int | None = None
    position_steps: int = 0
    limits_steps: tuple[int, int] = (P.DEFAULT_MIN_STEPS, P.DEFAULT_MAX_STEPS)
    next_seq: int = 100
    counts: dict = field(default_factory=dict)

    def fresh_seq(self) -> int:
        self.next_seq = self.next_seq % P.SEQ_MAX + 1
        if self.next_seq == self.last_seq:
            self.next_seq = self.next_seq % P.SEQ_MAX + 1
        return self.next_seq


def expected_errors(case: bytes, st: ModelState) -> list[tuple[int, ErrorCode]] | None:
    """The error replies a board sends for ``case``, or ``None`` if something would execute.

    Updates ``st.last_seq`` as the board would (only when the whole case is acceptable).
    """
    out: list[tuple[int, ErrorCode]] = []
    last = st.last_seq
    for line in case.split(b"\n")[:-1]:
        if len(line) > P.LINE_MAX:
            out.append((P.guess_seq(line[:P.LINE_MAX]), ErrorCode.OVERFLOW))
            continue
        try:
            req = P.parse_request(line)
        except P.RequestError as exc:
            out.append((exc.seq, exc.code))
            continue
        if req is None:
            continue
        if req.seq == last:  # duplicate handling is tested elsewhere
            return None
        if req.cmd not in P.COMMAND_ARITY:
            code = ErrorCode.UNKNOWN
        elif req.args is None:
            code = ErrorCode.SYNTAX
        else:
            code = P.check_args(req.cmd, req.args, position_steps=st.position_steps,
                                limits_steps=st.limits_steps, moving=False)
            if code is None:
                return None  # a valid command: not a rejection case
        out.append((req.seq, code))
        last = req.seq
    st.last_seq = last
    return out


def _valid_payload(rng: random.Random, seq: int) -> bytes:
    cmd = rng.choice(["MOVE", "PWM", "STOP", "HB", "HBSTOP", "CFG", "ZERO", "PING", "HELLO"])
    args = {
        "MOVE": lambda: [rng.randint(-50, 50)],
        "PWM": lambda: [rng.randint(-255, 255)],
        "HB": lambda: [rng.randint(1, 100), rng.randint(1, 2000)],
        "CFG": lambda: [-rng.randint(0, 2000), rng.randint(1, 9000), rng.randint(1, 5000),
                        rng.randint(0, 100), rng.randint(50, 1000)],
    }.get(cmd, lambda: [])()
    return " ".join([str(seq), cmd, *map(str, args)]).encode()


_BAD_PAYLOADS = [
    "{s} MOVE", "{s} MOVE 1 2", "{s} MOVE +3", "{s} MOVE 03", "{s} MOVE -0", "{s} MOVE 3.5",
    "{s} MOVE 12345678", "{s} MOVE 999999", "{s} MOVE -99999", "{s} MOVE 1000001", "{s} PWM 256",
    "{s} PWM -256", "{s} PWM x", "{s} PWM", "{s} move 3", "{s} JUMP 3", "{s}  PING", "{s} PING ",
    " {s} PING", "{s}", "0 PING", "65536 PING", "0{s} PING", "{s} HB 0 100", "{s} HB 4001 1",
    "{s} HB 100 5001", "{s} HB 1000 1000", "{s} HB 1", "{s} CFG 1 10 800 50 300",
    "{s} CFG -10 -5 800 50 300", "{s} CFG -10 10 0 50 300", "{s} CFG -10 10 800 50 10",
    "{s} CFG -10 10 800 10001 300", "{s} CFG -10 10 800 50", "{s} STOP 1", "{s} PING\tX",
    "{s} P\x01NG", "{s} PING\x00", "{s} \x80PWM 1", "{s} PWM 1 1 1 1 1 1 1",
    "{s} ZERO 0", "{s} HELLO 1", "{s} CFG 0 0 800 50 300", "-{s} PING", "{s}x PING",
]


def make_case(rng: random.Random, st: ModelState) -> tuple[str, bytes, list]:
    """Draw one rejection case: ``(kind, bytes, expected_errors)``."""
    while True:
        kind = rng.choice(KINDS)
        seq = st.fresh_seq()
        good = P.frame(_valid_payload(rng, seq))
        if kind == "bitflip":
            b = bytearray(good[:-1])
            for _ in range(rng.randint(1, 3)):
                i = rng.randrange(len(b))
                b[i] ^= 1 << rng.randrange(8)
            case = bytes(b).replace(b"\n", b"") + b"\n"
        elif kind == "truncate":
            case = good[:rng.randrange(1, len(good) - 1)] + b"\n"
        elif kind == "garbage":
            alphabet = rng.choice([None, b"0123456789 *ABCDEFMOVEPWM-\r"])
            n = rng.randint(1, 90)
            if alphabet is None:
                body = bytes(rng.randrange(256) for _ in range(n))
            else:
                body = bytes(rng.choice(alphabet) for _ in range(n))
            case = body.replace(b"\n", b"") + b"\n"
        elif kind == "overlong":
            pad = b" " + bytes(rng.choice(b"0123456789") for _ in range(rng.randint(60, 120)))
            case = P.frame(good[:-5] + pad) if rng.random() < 0.5 else good[:-1] + pad + b"\n"
        elif kind == "framed":
            case = P.frame(rng.choice(_BAD_PAYLOADS).format(s=seq).encode("latin-1"))
        elif kind == "edit":
            b = bytearray(good[:-1])
            op = rng.choice(["ins", "del", "swap", "dup"])
            i = rng.randrange(len(b))
            if op == "ins":
                b.insert(i, rng.randrange(32, 127))
            elif op == "del":
                del b[i]
            elif op == "swap" and i + 1 < len(b):
                b[i], b[i + 1] = b[i + 1], b[i]
            else:
                b[i:i] = b[i:i + rng.randint(1, 4)]
            case = bytes(b).replace(b"\n", b"") + b"\n"
        elif kind == "crcdigit":
            b = bytearray(good)
            i = len(b) - 1 - rng.randint(1, 2)
            b[i] = rng.choice([c for c in b"0123456789ABCDEFGZ*  " if c != b[i]])
            case = bytes(b)
        else:  # multi: several bad lines in one write, plus blank lines
            parts = []
            for _ in range(rng.randint(2, 4)):
                b = bytearray(P.frame(_valid_payload(rng, st.fresh_seq()))[:-1])
                b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
                parts.append(bytes(b).replace(b"\n", b""))
            case = b"\n".join(parts) + rng.choice([b"\n", b"\n\n", b"\r\n\n"])
        trial = ModelState(st.last_seq, st.position_steps, st.limits_steps, st.next_seq)
        exp = expected_errors(case, trial)
        if exp is None:
            continue
        st.last_seq = trial.last_seq
        st.counts[kind] = st.counts.get(kind, 0) + 1
        return kind, case, exp
