"""The pure-Python emulated board: protocol rules, watchdog, callbacks, fuzzing, end to end."""

from __future__ import annotations

import os
import random
import select
import time

import pytest

from cflab.config import SerialPortConfig, StageConfig
from cflab.devices import DeviceError, LinkLostError
from cflab.hardware import uno_protocol as P
from cflab.hardware.emulators.uno import EmulatedBoard
from cflab.hardware.serial_link import SerialLink
from cflab.hardware.uno_protocol import ErrorCode
from tests.firmware.fuzzcases import ModelState, make_case


class Raw:
    """Unbuffered access to the board's pty slave."""

    def __init__(self, board: EmulatedBoard) -> None:
        self.fd = os.open(board.port, os.O_RDWR | os.O_NOCTTY)
        self.buf = b""

    def send(self, data: bytes) -> None:
        os.write(self.fd, data)

    def reply(self, timeout_s: float = 1.0) -> P.Reply:
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self.buf:
            r, _, _ = select.select([self.fd], [], [], max(0.0, deadline - time.monotonic()))
            assert r, f"no reply (have {self.buf!r})"
            self.buf += os.read(self.fd, 4096)
        line, self.buf = self.buf.split(b"\n", 1)
        return P.parse_reply(line + b"\n")

    def close(self) -> None:
        os.close(self.fd)


@pytest.fixture
def board():
    moves, pwms = [], []
    b = EmulatedBoard(on_move=moves.append, on_pwm=pwms.append)
    b.moves, b.pwms = moves, pwms
    yield b
    b.close()


@pytest.fixture
def raw(board):
    r = Raw(board)
    yield r
    r.close()


def test_move_ack_after_duration_and_settle(board, raw):
    raw.send(P.frame(b"5 CFG -100 100 1000 30 300"))
    assert raw.reply().ok
    t0 = time.monotonic()
    raw.send(P.frame(b"6 MOVE 20"))
    r = raw.reply()
    dt = time.monotonic() - t0
    assert r.seq == 6 and r.ints() == (20,)
    assert 0.045 <= dt < 0.2, dt  # 20 steps at 1 kHz + 30 ms settle
    assert board.moves == [20] and board.stage_pulses == 20


def test_busy_limit_and_duplicate_rules(board, raw):
    raw.send(P.frame(b"7 MOVE 200"))  # 250 ms at the default 800 Hz
    raw.send(P.frame(b"8 MOVE 1"))
    r = raw.reply()
    assert (r.seq, r.code) == (8, ErrorCode.BUSY)
    raw.send(P.frame(b"7 MOVE 200"))  # retry of the pending move: no second reply, no second move
    r = raw.reply()
    assert r.seq == 7 and r.ints() == (200,)
    raw.send(P.frame(b"9 MOVE 8000"))
    r = raw.reply()
    assert (r.seq, r.code) == (9, ErrorCode.LIMIT)
    raw.send(P.frame(b"9 MOVE 8000"))
    assert raw.reply().code == ErrorCode.LIMIT, "cached error reply"
    raw.send(P.frame(b"9 PING"))
    assert raw.reply().code == ErrorCode.SEQ
    assert board.stage_pulses == 200 and board.moves == [200]


def test_watchdog_and_pwm_callback(board, raw):
    raw.send(P.frame(b"3 CFG -1000 8000 800 50 100"))
    assert raw.reply().ok
    raw.send(P.frame(b"4 PWM -120"))
    assert raw.reply().ints() == (-120,)
    time.sleep(0.2)
    assert board.pwm == 0 and board.watchdog_tripped
    assert board.pwms == [-120, 0]
    raw.send(P.frame(b"5 PING"))
    assert raw.reply().ints() == (0, 0, 4)


def test_overflow_and_blank_lines(raw):
    raw.send(b"\n\r\n" + b"12 PING" + b" 1" * 40 + b"\n")
    r = raw.reply()
    assert (r.seq, r.code) == (12, ErrorCode.OVERFLOW)


def test_fuzz_board_parser_matches_model(board, raw):
    """3000 seeded rejection cases: the board answers exactly the model's codes; nothing acts."""
    raw.send(P.frame(b"1 PWM 33"))
    assert raw.reply().ok
    raw.send(P.frame(b"2 CFG -1000 8000 800 50 10000"))
    assert raw.reply().ok
    st = ModelState(last_seq=2, next_seq=10)
    rng = random.Random(99)
    n_exec = len(board.executed)
    for _ in range(3000):
        kind, case, exp = make_case(rng, st)
        ping = st.fresh_seq()
        raw.send(case + P.frame(b"%d PING" % ping))
        got = []
        while True:
            r = raw.reply()
            if r.ok:
                break
            got.append((r.seq, r.code))
        assert r.seq == ping and got == exp, (kind, case, exp, got)
        st.last_seq = ping
    assert all(c == "PING" for _, c, _ in board.executed[n_exec:])
    assert board.stage_pulses == 0 and board.pwm == 33 and board.moves == []
    assert len(st.counts) == 8


def test_acquisition_end_to_end_and_resume(tmp_path):
    pytest.importorskip("cflab.sim.twin")
    from tests.firmware.e2e import run_acquisition

    stage = StageConfig(step_rate_hz=5000.0, settle_s=0.001)
    with EmulatedBoard() as board:
        link = SerialLink(SerialPortConfig(port=board.port, timeout_s=0.5), stage)
        try:
            with pytest.raises(LinkLostError):
                run_acquisition(link, tmp_path / "ds", n_samples=8, fail_after=5)
            assert board.position_steps == 15 == link.stage.position_steps
            # resuming on hardware checks that the stage is still where the data set ends
            link.stage.move_steps(1)
            with pytest.raises(DeviceError, match="cannot resume"):
                run_acquisition(link, tmp_path / "ds", n_samples=8, resume=True)
            link.stage.move_steps(-1)
            result, twin = run_acquisition(link, tmp_path / "ds", n_samples=8, resume=True)
            assert result.n_new == 3 and board.position_steps == 24 == twin.stage.position_steps
            assert list(result.to_pandas()["stage_steps"]) == [3, 6, 9, 12, 15, 18, 21, 24]
        finally:
            link.close()


def test_unconfigured_flag_set_at_reset_cleared_by_cfg(board, raw):
    """As the firmware (tests/firmware): PING flag bit 3 from reset until a valid CFG."""
    from tests.board_checks import check_unconfigured_flag

    check_unconfigured_flag(raw, reset=lambda: board.reset(0.0))
