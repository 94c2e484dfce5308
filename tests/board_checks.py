"""Checks shared by the firmware (in simavr) and the Python board: the same bytes, the same
replies."""

from __future__ import annotations

from cflab.hardware import uno_protocol as P
from cflab.hardware.uno_protocol import ErrorCode


def check_unconfigured_flag(raw, reset=None) -> None:
    """PING flag bit 3 from reset until a valid CFG (a refused CFG leaves it set); ``raw`` has
    ``send(bytes)`` and ``reply()``; ``reset()``, when given, resets the board and the flag must
    be back."""
    raw.send(P.frame(b"1 PING"))
    assert raw.reply().ints()[2] == P.FLAG_UNCONFIGURED
    raw.send(P.frame(b"2 HELLO"))
    assert raw.reply().ok
    raw.send(P.frame(b"3 CFG 10 20 800 50 300"))  # limits exclude position 0: RANGE
    assert raw.reply().code == ErrorCode.RANGE
    raw.send(P.frame(b"4 PING"))
    assert raw.reply().ints()[2] & P.FLAG_UNCONFIGURED
    raw.send(P.frame(b"5 CFG -1000 8000 800 50 300"))
    assert raw.reply().ok
    raw.send(P.frame(b"6 PING"))
    assert raw.reply().ints() == (0, 0, 0)
    if reset is not None:
        reset()
        raw.send(P.frame(b"7 PING"))
        assert raw.reply().ints() == (0, 0, P.FLAG_UNCONFIGURED)
