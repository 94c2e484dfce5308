"""Host driver behaviour against the Python emulated board: retries, timeouts, errors, parsing."""

from __future__ import annotations

import logging
import random

import pytest

from cflab.config import SerialPortConfig, StageConfig
from cflab.devices import Heartbeat, InsertionMotor, LinkLostError, Stage, TravelLimitError
from cflab.hardware import uno_protocol as P
from cflab.hardware.emulators.uno import EmulatedBoard
from cflab.hardware.serial_link import (
    DeviceErrorCode,
    DeviceTravelLimitError,
    ProtocolVersionError,
    SerialLink,
    stage_limits_steps,
)
from cflab.hardware.uno_protocol import ErrorCode

FAST_STAGE = StageConfig(step_rate_hz=5000.0, settle_s=0.0)


@pytest.fixture
def board():
    b = EmulatedBoard()
    yield b
    b.close()


def _link(board, stage=FAST_STAGE, **kw) -> SerialLink:
    kw.setdefault("timeout_s", 0.15)
    kw.setdefault("connect_timeout_s", 1.0)
    return SerialLink(SerialPortConfig(port=board.port, **kw), stage)


def test_crc8_reference_vector():
    assert P.crc8(b"123456789") == 0xF4  # CRC-8/SMBUS check value
    assert P.frame(b"17 HELLO") == b"17 HELLO *25\n"


def test_config_validation_names_the_field():
    for kw, name in [({"port": ""}, "serial.port"), ({"baudrate": 0}, "serial.baudrate"),
                     ({"timeout_s": -1.0}, "serial.timeout_s"), ({"retries": -1}, "serial.retries"),
                     ({"watchdog_ms": 10}, "serial.watchdog_ms"),
                     ({"keepalive": 1}, "serial.keepalive")]:
        with pytest.raises(ValueError, match=name):
            SerialPortConfig(**{"port": "/dev/null", **kw})


def test_stage_limits_in_steps():
    # -5 mm and 40 mm at 6.25 µm per micro-step
    assert stage_limits_steps(StageConfig()) == (-800, 6400)


def test_views_implement_device_protocols(board):
    link = _link(board)
    try:
        assert isinstance(link.stage, Stage)
        assert isinstance(link.motor, InsertionMotor)
        assert isinstance(link.heartbeat, Heartbeat)
        assert link.stage.step_m == pytest.approx(6.25e-6)
        assert board.limits_steps == (-800, 6400) and board.settle_ms == 0
    finally:
        link.close()


def test_move_heartbeat_and_pwm(board):
    link = _link(board)
    try:
        link.stage.move_steps(12)
        assert link.stage.position_steps == 12 == board.position_steps
        link.motor.set_pwm(-300.4)
        assert board.pwm == -255
        link.heartbeat.start(amplitude_m=1e-4, rate_hz=1.2)
        assert board.heartbeat == (20, 1200)
        with pytest.raises(ValueError, match="heartbeat"):
            link.heartbeat.start(amplitude_m=0.1, rate_hz=5.0)
        link.heartbeat.stop()
        assert board.heartbeat is None
    finally:
        link.close()
    assert board.pwm == 0, "close() stops the motor"


def test_travel_limit_refused_without_motion(board):
    link = _link(board)
    try:
        n_exec = len(board.executed)
        with pytest.raises(TravelLimitError):
            link.stage.move_steps(8001)
        assert len(board.executed) == n_exec, "host-side refusal sends nothing"
        with pytest.raises(DeviceTravelLimitError) as exc:
            link.request("MOVE", -1001)
        assert exc.value.code == ErrorCode.LIMIT and board.stage_pulses == 0
        assert link.stage.position_steps == 0
    finally:
        link.close()


def test_device_error_code_raised(board):
    link = _link(board)
    try:
        with pytest.raises(DeviceErrorCode) as exc:
            link.request("PWM", 999)
        assert exc.value.code == ErrorCode.RANGE and "PWM 999" in str(exc.value)
        assert board.pwm == 0
    finally:
        link.close()


def test_timeout_raises_link_lost_after_retries(board, caplog):
    link = _link(board, retries=2)
    try:
        board.faults.mute = True
        with caplog.at_level(logging.DEBUG, logger="cflab.hardware.serial_link"):
            with pytest.raises(LinkLostError, match="3 attempt"):
                link.ping()
        assert sum("attempt" in r.getMessage() for r in caplog.records) == 3
        # three identical lines were sent: one PING executed, two answered from the cache
        assert [c for _, c, _ in board.executed].count("PING") == 1
    finally:
        board.faults.mute = False
        link.close()


def test_dropped_reply_is_retried_with_same_sequence_number(board):
    link = _link(board)
    try:
        board.faults.drop_replies = 1
        link.stage.move_steps(5)
        assert board.stage_pulses == 5 and link.stage.position_steps == 5
        moves = [s for s, c, _ in board.executed if c == "MOVE"]
        assert len(moves) == 1, "the retry must not move again"
    finally:
        link.close()


def test_corrupted_reply_is_retried(board):
    link = _link(board)
    try:
        board.faults.corrupt_replies = 2
        assert link.ping() == (0, 0, 0)
        assert [c for _, c, _ in board.executed].count("PING") == 1
    finally:
        link.close()


def test_stale_sequence_numbers_are_discarded(board):
    link = _link(board)
    try:
        board.faults.wrong_seq_replies = 1
        link.motor.set_pwm(40)
        assert board.pwm == 40
    finally:
        link.close()


def test_corrupted_request_is_retried(board):
    link = _link(board)
    try:
        orig = link._ser.write
        calls = []

        def flaky(data):
            calls.append(data)
            if len(calls) == 1:  # corrupt the first attempt on the wire
                data = data.replace(b"MOVE", b"MOVF")
            return orig(data)

        link._ser.write = flaky
        link.stage.move_steps(3)
        assert calls[0] == calls[1], "a retry re-sends the identical line"
        assert board.errors[-1][1] == ErrorCode.CRC and board.stage_pulses == 3
    finally:
        link.close()


def test_version_mismatch(board):
    board.faults.version = 2
    with pytest.raises(ProtocolVersionError, match="version 2"):
        _link(board)


def test_no_board_is_link_lost():
    with pytest.raises(LinkLostError):
        SerialLink(SerialPortConfig(port="/dev/nonexistent-cflab"))


def test_silent_board_handshake_times_out(board):
    board.faults.mute = True
    with pytest.raises(LinkLostError, match="HELLO"):
        _link(board, connect_timeout_s=0.3)


def test_every_exchange_logged_at_debug(board, caplog):
    with caplog.at_level(logging.DEBUG, logger="cflab.hardware.serial_link"):
        link = _link(board)
        link.ping()
        link.close()
    lines = [r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG]
    assert any("HELLO" in m and "-> " in m for m in lines)
    assert any("PING" in m and "OK 0 0 0" in m for m in lines)


def test_fuzz_reply_parser():
    """4000 seeded random and corrupted replies: only ReplyParseError, never a wrong Reply."""
    rng = random.Random(7)
    valid = [P.frame(p) for p in (b"17 OK", b"18 OK 3", b"65535 OK CFLAB 1 0 -1000 8000 800 50 300",
                                  b"19 ERR 4 RANGE", b"0 ERR 1 CRC", b"20 OK -5 255 7")]
    for line in valid:
        assert P.parse_reply(line).seq in (17, 18, 65535, 19, 0, 20)
    n_raised = n_ok = 0
    for k in range(4000):
        base = rng.choice(valid)
        mode = k % 4
        if mode == 0:
            data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 80)))
        elif mode == 1:  # 1..3 bit flips: CRC-8 with poly 0x07 catches all odd-weight errors
            b = bytearray(base[:-1])
            flips = rng.choice([1, 3])
            for i in rng.sample(range(len(b) * 8), flips):
                b[i // 8] ^= 1 << (i % 8)
            data = bytes(b) + b"\n"
        elif mode == 2:
            data = base[:rng.randrange(len(base))]
        else:
            data = P.frame(bytes(rng.choice(b"0123456789 OKER-ABC")
                                 for _ in range(rng.randint(1, 30))))
        try:
            P.parse_reply(data)
        except P.ReplyParseError:
            n_raised += 1
            continue
        n_ok += 1
        assert mode in (0, 2, 3), f"a corrupted reply was accepted: {data!r}"
        if mode == 2:
            assert data.rstrip(b"\n") == base.rstrip(b"\n")
        assert P.frame(data.rstrip(b"\n")[:-4]) == data.rstrip(b"\n") + b"\n"
    assert n_raised > 3000 and n_raised + n_ok == 4000


def test_deadline_stops_a_duty_that_is_not_renewed(board):
    # the host-side deadline (SerialMotor.deadline_s): a stalled controller's last duty is
    # stopped within about the deadline, not kept alive by the keep-alive until the 300 ms
    # firmware watchdog (which the keep-alive never lets trip)
    import time

    link = _link(board)
    try:
        link.motor.deadline_s = 0.08
        for _ in range(8):  # renewed every 40 ms: it keeps running
            link.motor.set_pwm(120)
            time.sleep(0.04)
        assert board.pwm == 120 and link.motor.deadline_stops == 0
        t0 = time.monotonic()
        # until the STOP's reply is in too (the board zeroes its duty before the host has read
        # the acknowledgement)
        while (board.pwm or link.motor.pwm or not link.motor.deadline_stops) and (
                time.monotonic() - t0 < 1.0):
            time.sleep(0.002)
        stopped_after_s = time.monotonic() - t0
        assert board.pwm == 0 and link.motor.pwm == 0
        assert link.motor.deadline_stops == 1
        assert not board.watchdog_tripped, "stopped by the host's STOP, not the watchdog"
        # within the deadline plus the thread's 10 ms poll, well before the 300 ms watchdog
        assert stopped_after_s < 0.3, stopped_after_s
        link.motor.set_pwm(50)  # the next command runs again
        assert board.pwm == 50
        link.motor.deadline_s = None  # off: the keep-alive keeps it running
        link.motor.set_pwm(60)
        time.sleep(0.4)
        assert board.pwm == 60
    finally:
        link.close()


def test_a_short_reset_is_caught_after_the_retry_that_outlived_it(board):
    """A reset whose boot ends within the retries: the command's retry succeeds on the fresh
    board, but the link then checks the board (a reply after a silence) and finds the firmware's
    'unconfigured' flag: LinkInconsistentError, the motor stopped, further commands refused."""
    from cflab.exceptions import LinkInconsistentError

    link = _link(board, timeout_s=0.15, retries=4)
    try:
        link.motor.set_pwm(50)
        assert board.pwm == 50
        board.reset(0.2)  # bytes lost for 0.2 s: the first attempt, not the later ones
        with pytest.raises(LinkInconsistentError, match="reset since it was configured"):
            link.motor.set_pwm(60)
        assert board.pwm == 0 and board.resets == 1
        with pytest.raises(LinkLostError, match="inconsistent"):
            link.motor.set_pwm(10)
    finally:
        link.close()


def test_a_reset_between_commands_is_caught_by_the_keep_alive_ping(board):
    """No silence at all (a reset with no boot wait between two commands): the next PING sees
    the flag."""
    from cflab.exceptions import LinkInconsistentError

    link = _link(board)
    try:
        assert link.ping()[2] & P.FLAG_UNCONFIGURED == 0  # configured at open
        board.reset(0.0)
        with pytest.raises(LinkInconsistentError, match="unconfigured"):
            link.ping()
    finally:
        link.close()
