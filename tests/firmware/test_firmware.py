"""The real UNO firmware in simavr: pins, registers and timing seen through the bridge's event
log."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import serial

from cflab.config import SerialPortConfig
from cflab.devices import TravelLimitError
from cflab.hardware import uno_protocol as P
from cflab.hardware.emulators.simavr_board import F_CPU_HZ, PORTB, PORTD, SimBoard
from cflab.hardware.serial_link import DeviceErrorCode, DeviceTravelLimitError, SerialLink
from cflab.hardware.uno_protocol import ErrorCode

from .fuzzcases import ModelState, make_case

pytestmark = pytest.mark.firmware

STAGE_STEP, STAGE_DIR, MOTOR_DIR, MOTOR_PWM = 2, 3, 4, 5  # PORTD bits
HB_STEP, HB_DIR = 0, 1  # PORTB bits
CYCLES_PER_MS = F_CPU_HZ // 1000


def _link(board: SimBoard, **kw) -> SerialLink:
    kw.setdefault("timeout_s", 3.0)
    return SerialLink(SerialPortConfig(port=board.port, **kw))


def _wait_for_watchdog_stop(board: SimBoard, index: int):
    """Wait (at most 5 s wall) until the motor duty is 0; return the duty changes since
    ``index`` and the simulated time from the last line the firmware received to the stop, ms."""
    deadline = time.monotonic() + 5.0
    while board.duty() != 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    changes = board.duty_changes(index)
    assert changes and changes[-1][1] == 0
    last_rx = board.lines(index, "RX")[-1]
    return changes, (changes[-1][0] - last_rx.cycle) / CYCLES_PER_MS


def _keep_alive_for_board_ms(board: SimBoard, link: SerialLink, ms: float) -> None:
    """PING every 0.1 s (wall) until the board's own clock has advanced ``ms`` (at most 30 s
    wall). simavr runs slower than real time on a loaded machine, so a wall-clock wait would
    give the firmware less time than the test means."""
    start = board.events[-1].cycle if board.poll() else 0
    deadline = time.monotonic() + 30.0
    while True:
        link.ping()
        time.sleep(0.1)
        board.poll()
        if (board.events[-1].cycle - start) / CYCLES_PER_MS >= ms:
            return
        assert time.monotonic() < deadline, f"the simulated board did not advance {ms} ms in 30 s"


class RawPort:
    """Hand-made request lines on the board's pty."""

    def __init__(self, port: str) -> None:
        self.ser = serial.Serial(port, 115200, timeout=3.0)

    def send(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def reply(self) -> P.Reply:
        line = self.ser.readline()
        assert line.endswith(b"\n"), f"no reply line (got {line!r})"
        return P.parse_reply(line)

    def until(self, seq: int) -> list[P.Reply]:
        """Replies up to and including the one for ``seq``."""
        out = []
        while True:
            r = self.reply()
            out.append(r)
            if r.seq == seq and r.ok:
                return out

    def close(self) -> None:
        self.ser.close()


def test_handshake_reports_version_and_limits(sim_board):
    link = _link(sim_board)
    try:
        version, pos, lo, hi, rate, settle, wd = link.hello
        assert version == P.PROTOCOL_VERSION
        assert (pos, lo, hi, rate, settle, wd) == (0, -1000, 8000, 800, 50, 300)
        assert link.ping() == (0, 0, 0)
    finally:
        link.close()


def test_move_pulses_dir_and_settled_ack(sim_board):
    link = _link(sim_board)
    try:
        i = sim_board.poll()
        link.stage.move_steps(7)
        rises = sim_board.edges(i, PORTD, STAGE_STEP)
        assert len(rises) == 7
        assert sim_board.level_at(len(sim_board.events), PORTD, STAGE_DIR) == 1
        assert link.stage.position_steps == 7
        # pulse spacing ~ 1 / 800 Hz; the ack leaves only after the settle delay (50 ms)
        gaps_ms = [(b - a) / CYCLES_PER_MS for a, b in zip(rises, rises[1:])]
        assert all(1.2 <= g <= 1.5 for g in gaps_ms), gaps_ms
        ack = [e for e in sim_board.lines(i, "TX") if e.value.startswith(b"%d OK" % link._seq)]
        assert len(ack) == 1
        settle_ms = (ack[0].cycle - rises[-1]) / CYCLES_PER_MS
        assert 50.0 <= settle_ms <= 53.0, settle_ms

        j = sim_board.poll()
        link.stage.move_steps(-4)
        assert len(sim_board.edges(j, PORTD, STAGE_STEP)) == 4
        assert sim_board.level_at(len(sim_board.events), PORTD, STAGE_DIR) == 0
        assert link.stage.position_steps == 3 == link.ping()[0]
    finally:
        link.close()


def test_pwm_sets_compare_register_and_direction(sim_board):
    link = _link(sim_board)
    try:
        link.motor.set_pwm(200)
        assert sim_board.regs["OCR0B"] == 200
        assert sim_board.regs["TCCR0A"] & (1 << 5), "COM0B1 must connect OC0B to D5"
        assert sim_board.duty() == 200
        assert (sim_board.regs["PORTD"] >> MOTOR_DIR) & 1 == 1
        link.motor.set_pwm(-100)
        assert sim_board.duty() == 100
        assert (sim_board.regs["PORTD"] >> MOTOR_DIR) & 1 == 0
        link.motor.set_pwm(-400)  # clamped by the driver
        assert sim_board.duty() == 255 and link.motor.pwm == -255
        link.motor.stop()
        assert sim_board.duty() == 0
        with pytest.raises(DeviceErrorCode) as exc:
            link.request("PWM", 256)  # the firmware's own range check
        assert exc.value.code == ErrorCode.RANGE
        assert sim_board.duty() == 0
    finally:
        link.close()


def test_watchdog_zeroes_motor_when_host_goes_silent(sim_board):
    link = _link(sim_board, keepalive=False)
    try:
        i = sim_board.poll()
        link.motor.set_pwm(150)
        assert sim_board.duty() == 150
        changes, silent_ms = _wait_for_watchdog_stop(sim_board, i)
        assert [d for _, d in changes] == [150, 0]
        assert b" PWM 150 " in sim_board.lines(i, "RX")[-1].value  # the host went silent after it
        assert 300.0 <= silent_ms <= 310.0, silent_ms
        assert link.ping()[2] & 4, "watchdog flag"
    finally:
        link.close()


def test_travel_limits_refused_without_motion(sim_board):
    link = _link(sim_board)
    try:
        i = sim_board.poll()
        rx_before = len(sim_board.lines(0, "RX"))
        with pytest.raises(TravelLimitError):
            link.stage.move_steps(8001)  # host-side check: nothing is even sent
        assert len(sim_board.lines(0, "RX")) == rx_before
        with pytest.raises(DeviceTravelLimitError) as exc:
            link.request("MOVE", -1001)  # bypass the host check: the firmware refuses
        assert exc.value.code == ErrorCode.LIMIT and isinstance(exc.value, TravelLimitError)
        assert sim_board.edges(i, PORTD, STAGE_STEP) == []
        assert link.ping()[0] == 0
    finally:
        link.close()


def test_duplicate_sequence_number_is_not_executed_twice(sim_board):
    raw = RawPort(sim_board.port)
    try:
        i = sim_board.poll()
        line = P.frame(b"500 MOVE 5")
        raw.send(line)
        first = raw.reply()
        raw.send(line)  # a retry after the reply: answered from the cache
        second = raw.reply()
        assert first == second and first.ok and first.ints() == (5,)
        # a retry while the move is still running: one reply, after it settled
        long = P.frame(b"501 MOVE 400")
        raw.send(long)
        time.sleep(0.05)
        raw.send(long)
        r = raw.reply()
        assert r.seq == 501 and r.ints() == (405,)
        raw.send(P.frame(b"502 PING"))
        assert raw.reply().seq == 502, "exactly one reply to the duplicated MOVE"
        # same seq, different content: refused
        raw.send(P.frame(b"502 MOVE 9"))
        r = raw.reply()
        assert not r.ok and r.code == ErrorCode.SEQ
        assert len(sim_board.edges(i, PORTD, STAGE_STEP)) == 405
    finally:
        raw.close()


def test_corrupted_lines_rejected_without_pin_change(sim_board):
    link = _link(sim_board)
    link.motor.set_pwm(100)
    raw = RawPort(sim_board.port)
    try:
        link.stop_keepalive()
        raw.send(P.frame(b"900 CFG -1000 8000 800 50 10000"))  # long watchdog for this test
        assert raw.reply().ok
        good = P.frame(b"901 MOVE 5")
        cases = {
            "bit flip": bytes([good[0] ^ 0x01]) + good[1:],
            "bit flip in arg": good.replace(b"5 *", b"7 *"),
            "truncated": good[:-3] + b"\n",
            "no checksum": b"901 MOVE 5\n",
            "garbage": bytes(range(0x80, 0xA0)) + b"\n",
            "overlong": b"902 PWM 200" + b" 0" * 40 + b"\n",
            "bad arg": P.frame(b"903 PWM 300"),
        }
        i = sim_board.poll()
        expected = {"bit flip": ErrorCode.CRC, "bit flip in arg": ErrorCode.CRC,
                    "truncated": ErrorCode.SYNTAX, "no checksum": ErrorCode.SYNTAX,
                    "garbage": ErrorCode.SYNTAX, "overlong": ErrorCode.OVERFLOW,
                    "bad arg": ErrorCode.RANGE}
        for name, data in cases.items():
            raw.send(data)
            r = raw.reply()
            assert not r.ok and r.code == expected[name], (name, r)
        assert sim_board.since(i) and all(e.name in ("RX", "TX") for e in sim_board.since(i)), \
            "no register or pin may change"
        assert sim_board.duty() == 100
    finally:
        raw.close()
        link._close_port()


def test_fuzz_firmware_parser_never_actuates(sim_board):
    """≥1000 seeded rejection cases; each answered with the model's error codes, nothing moves."""
    raw = RawPort(sim_board.port)
    try:
        raw.send(P.frame(b"1 HELLO"))
        assert raw.reply().ok
        raw.send(P.frame(b"2 CFG -1000 8000 800 50 10000"))
        assert raw.reply().ok
        raw.send(P.frame(b"3 PWM 77"))
        assert raw.reply().ok
        st = ModelState(last_seq=3, next_seq=10)
        rng = random.Random(20240611)
        start = sim_board.poll()
        n_cases = 2000
        mismatches = []
        for k in range(n_cases):
            kind, case, exp = make_case(rng, st)
            ping = st.fresh_seq()
            raw.send(case + P.frame(b"%d PING" % ping))
            got = raw.until(ping)
            st.last_seq = ping
            errs = [(r.seq, r.code) for r in got[:-1]]
            assert all(not r.ok for r in got[:-1]), (kind, case, got)
            if errs != exp:
                mismatches.append((kind, case, exp, errs))
            assert got[-1].ints() == (0, 77, 0), (kind, case, got[-1])
        assert not mismatches, mismatches[:5]
        changed = [e for e in sim_board.since(start) if e.name not in ("RX", "TX")]
        assert changed == [], changed[:5]
        assert sum(st.counts.values()) == n_cases and len(st.counts) == 8
    finally:
        raw.close()


def test_heartbeat_oscillates_and_returns_to_rest(sim_board):
    link = _link(sim_board)
    try:
        i = sim_board.poll()
        link.heartbeat.start(amplitude_m=40 * link.heartbeat.step_m, rate_hz=2.0)
        _keep_alive_for_board_ms(sim_board, link, 1200.0)  # 2.4 heartbeat periods, board time
        link.heartbeat.stop()
        _keep_alive_for_board_ms(sim_board, link, 200.0)
        portb = 0
        for e in sim_board.events[:i]:
            if e.name == PORTB:
                portb = e.value
        pos = peak = trough = 0  # heartbeat position from DIR at each STEP rising edge
        for e in sim_board.since(i):
            if e.name == PORTB:
                if (e.value >> HB_STEP) & 1 and not (portb >> HB_STEP) & 1:
                    pos += 1 if (e.value >> HB_DIR) & 1 else -1
                    peak, trough = max(peak, pos), min(trough, pos)
                portb = e.value
        assert peak == 40 and trough == -40, (peak, trough)
        assert pos == 0, "heartbeat must come back to its rest position"
        assert sim_board.edges(i, PORTD, STAGE_STEP) == [], "the stage must not move"
    finally:
        link.close()


def test_watchdog_check_brackets_the_firmware_stop(sim_board):
    """``bench.watchdog_check`` (notebook 08) infers the watchdog time from the host side only
    (silent for a while, then one PING). Against the simulated board's own cycle-exact log:
    each trial's verdict is what the firmware did, every stop came 300 ms after the last line,
    and in the board's time base the bisection brackets it. (The host's wall-clock numbers are
    compared only on the emulated board, tests/test_bench.py: simavr may run slower than real
    time on a loaded machine.)"""
    from types import SimpleNamespace

    from cflab.hardware.bench import watchdog_check

    link = _link(sim_board)
    try:
        # simavr may run well below real time when the machine is busy: the first trial must be
        # silent for >= 4 watchdog periods of *board* time, so measure the board's speed first
        i = sim_board.poll()
        link.ping()
        t0, n0 = time.monotonic(), sim_board.poll()
        time.sleep(0.5)
        link.ping()
        sim_board.poll()
        speed = (sim_board.events[-1].cycle - sim_board.events[n0 - 1].cycle) / CYCLES_PER_MS / (
            1000.0 * (time.monotonic() - t0))
        wd = watchdog_check(SimpleNamespace(link=link, motor=link.motor), pwm=150,
                            first_silent_factor=4.0 / min(1.0, max(speed, 0.05)))
        sim_board.poll()
        rx = sim_board.lines(i, "RX")
        tx = sim_board.lines(i, "TX")
        stops = [c for c, d in sim_board.duty_changes(i) if d == 0]
    finally:
        link.close()
    assert wd["tripped"] and wd["pwm_after"] == 0 and wd["pwm_running"] == 150, wd
    # each PWM 150 line, the next line (the PING) and whether the duty fell to 0 in between
    board = []
    for k, e in enumerate(rx):
        if b" PWM 150 " in e.value:
            nxt = rx[k + 1]
            assert b" PING" in nxt.value, nxt.value
            # the RX event is the line's last byte reaching the UART; the firmware may run its
            # watchdog check once more before it parses the line, so a stop up to the PING's
            # reply belongs to this trial (the host reads that reply's duty)
            reply = next(t.cycle for t in tx if t.cycle > nxt.cycle)
            stop = [c for c in stops if e.cycle < c < reply]
            board.append(((nxt.cycle - e.cycle) / CYCLES_PER_MS,
                          (stop[0] - e.cycle) / CYCLES_PER_MS if stop else None))
    board = board[1:]  # the first PWM/PING pair reads the running duty back, it is no trial
    assert [t for _, t in wd["trials"]] == [b[1] is not None for b in board], (wd["trials"], board)
    trips = [b[1] for b in board if b[1] is not None]
    assert trips and all(300.0 <= t <= 302.0 for t in trips), trips
    # the bracket in the board's time base: silences (PWM line to PING line, as the UART saw
    # them) that did not trip, below those that did, around the firmware's 300 ms watchdog. A
    # line is parsed a loop latency after its last byte arrives (the trips, timed from the
    # PWM line's arrival, show it: trip - 300 ms), so near the boundary a silence can differ
    # from the firmware's by up to that latency either way
    lo = max(s for s, t in board if t is None)
    hi = min(s for s, t in board if t is not None)
    latency_ms = max(trips) - 300.0
    assert lo < hi, (lo, hi)
    assert lo < 300.0 + latency_ms and hi > 300.0 - latency_ms, (lo, hi, latency_ms, trips)


def test_watchdog_stops_motor_after_host_process_is_killed(sim_board, tmp_path):
    script = textwrap.dedent(f"""
        import sys, time
        from cflab.config import SerialPortConfig
        from cflab.hardware.serial_link import SerialLink
        link = SerialLink(SerialPortConfig(port={sim_board.port!r}, timeout_s=3.0))
        link.motor.set_pwm(200)
        print("READY", flush=True)
        time.sleep(600)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY"
        i = sim_board.poll()
        time.sleep(1.0)  # the keep-alive holds the duty
        assert sim_board.duty() == 200 and sim_board.duty_changes(i) == []
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        _, silent_ms = _wait_for_watchdog_stop(sim_board, i)
        assert 300.0 <= silent_ms <= 310.0, silent_ms
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_acquisition_end_to_end_through_firmware(sim_board, tmp_path):
    from .e2e import run_acquisition

    link = _link(sim_board)
    try:
        i = sim_board.poll()
        result, twin = run_acquisition(link, tmp_path / "ds", n_samples=6)
        table = result.to_pandas()
        assert list(table["stage_steps"]) == [3, 6, 9, 12, 15, 18]
        assert len(sim_board.edges(i, PORTD, STAGE_STEP)) == 18
        assert twin.stage.position_steps == 18 == link.ping()[0]
        assert (result.path / "meta.json").exists()
    finally:
        link.close()


CONTROL_LOOP_SCRIPT = """
import sys, time
from types import SimpleNamespace
from cflab.control import PDConfig, sine_reference
from cflab.control.loop import SafetyConfig, TruthFrameEstimator, run_loop
from cflab.config import SerialPortConfig
from cflab.hardware.serial_link import SerialLink
from cflab.sim.manipulator import ManipulatorConfig, open_manipulator_twin

link = SerialLink(SerialPortConfig(port=sys.argv[1], timeout_s=3.0))
plant = open_manipulator_twin(ManipulatorConfig(render=False), seed=0)


class FirmwareAndPlantMotor:
    # every command goes to the firmware (the physical effect under test) and to the twin's
    # plant (so the loop has a force to close on)
    def set_pwm(self, pwm):
        link.motor.set_pwm(pwm)
        plant.motor.set_pwm(pwm)

    def stop(self):
        link.motor.stop()
        plant.motor.stop()


class PacedClock:
    # the twin's time advanced in step with the wall clock
    def now_s(self):
        return plant.clock.now_s()

    def sleep(self, dt_s):
        time.sleep(dt_s)
        plant.clock.sleep(dt_s)


rig = SimpleNamespace(camera=plant.camera, motor=FirmwareAndPlantMotor(), clock=PacedClock(),
                      heartbeat=None, config=None, backend="hardware", twin=plant.twin,
                      ground_truth=plant.ground_truth)
print("READY", flush=True)
# 0.2 N for 1 s, then a 0.2 Hz sine: about 4 s in, the reference falls at 0.1 N/s, so the motor
# is running (retracting) when the process is killed
run_loop(rig, TruthFrameEstimator(0.005, 0), sine_reference(0.2, 0.2, 0.2, 120.0, ramp_s=1.0),
         PDConfig(kp_pwm_per_N=2000.0, kd_pwm_s_per_N=25.0, period_s=0.1),
         safety=SafetyConfig(ood_guard=False))
"""


def test_control_loop_through_firmware_then_killed_watchdog_stops_motor(sim_board):
    """The control loop (cflab.control.run_loop) drives the real firmware's PWM through the
    serial driver for a few seconds; SIGKILL of the loop's process → the watchdog zeroes the
    motor output 300 ms after the last command line."""
    proc = subprocess.Popen([sys.executable, "-c", CONTROL_LOOP_SCRIPT, sim_board.port],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "READY", proc.stderr.read()
        i = sim_board.poll()
        time.sleep(4.0)  # the loop runs: PWM commands every 100 ms
        assert proc.poll() is None, proc.stderr.read()
        commands = [e for e in sim_board.lines(i, "RX") if b" PWM " in e.value]
        assert len(commands) >= 15, len(commands)  # ~10 per second of control
        assert sim_board.duty_changes(i), "the loop never changed the motor duty"
        assert sim_board.duty() != 0  # following the falling reference
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5)
        _, silent_ms = _wait_for_watchdog_stop(sim_board, i)
        assert 300.0 <= silent_ms <= 310.0, silent_ms
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _duty_zero_within(board: SimBoard, index: int, t_exc: float) -> tuple[float, float]:
    """Wait until the duty is 0; return (wall s after ``t_exc``, simulated ms from the last line
    the firmware received before the stop)."""
    deadline = time.monotonic() + 5.0
    while board.duty() != 0 and time.monotonic() < deadline:
        time.sleep(0.005)
    wall = time.monotonic() - t_exc
    changes = board.duty_changes(index)
    assert changes and changes[-1][1] == 0, changes
    rx = [e for e in board.lines(index, "RX") if e.cycle <= changes[-1][0]]
    return wall, (changes[-1][0] - rx[-1].cycle) / CYCLES_PER_MS if rx else 0.0


def test_failed_motor_command_stops_the_motor(sim_board, monkeypatch):
    """Issue 21: after any exception in a motor command the firmware's duty is 0 within 300 ms
    (a bad value and a lost reply: STOP at once; a closed port: the keep-alive ends and the
    watchdog fires 300 ms after the last line the firmware received)."""
    from cflab.devices import LinkLostError

    link = _link(sim_board, timeout_s=0.2, retries=1)
    try:
        # a bad value while running: nothing of it is sent, STOP is
        link.motor.set_pwm(80)
        assert sim_board.duty() == 80
        i = sim_board.poll()
        with pytest.raises(ValueError, match="pwm must be a finite number"):
            link.motor.set_pwm(float("nan"))
        wall, _ = _duty_zero_within(sim_board, i, time.monotonic())
        assert wall <= 0.3 and link.motor.pwm == 0
        assert not any(b"nan" in e.value.lower() for e in sim_board.lines(i, "RX"))

        # lost replies: the host cannot know the duty; STOP goes out anyway
        link.motor.set_pwm(90)
        i = sim_board.poll()
        read = link._ser.read
        monkeypatch.setattr(link._ser, "read", lambda n=1: b"")
        with pytest.raises(LinkLostError):
            link.motor.set_pwm(120)
        t_exc = time.monotonic()
        monkeypatch.setattr(link._ser, "read", read)
        wall, _ = _duty_zero_within(sim_board, i, t_exc)
        assert wall <= 0.3 and link.motor.pwm == 0

        # the port closes under a running motor: the watchdog stops it. A fresh link: if the
        # keep-alive also went unanswered in the lost-reply window above, the old link is void
        # by design (LinkInconsistentError until reopened)
        link.close()
        link = _link(sim_board, timeout_s=0.2, retries=1)
        link.motor.set_pwm(120)
        assert sim_board.duty() == 120
        i = sim_board.poll()
        link._ser.close()
        with pytest.raises(LinkLostError):
            link.motor.set_pwm(100)
        t_exc = time.monotonic()
        wall, silent_ms = _duty_zero_within(sim_board, i, t_exc)
        assert silent_ms <= 310.0, silent_ms
        assert link.motor.pwm == 0, "the host must not claim a running motor"
    finally:
        link._close_port()


def test_unconfigured_flag_set_at_reset_cleared_by_cfg(sim_board):
    """PING flag bit 3: set from reset until a valid CFG (a refused CFG leaves it set), so a
    host that configured the board can tell it was reset since."""
    from tests.board_checks import check_unconfigured_flag

    raw = RawPort(sim_board.port)
    try:
        check_unconfigured_flag(raw)
    finally:
        raw.close()


def test_acquisition_through_the_compiled_sketch_on_the_live_bench(firmware_build, tmp_path):
    """Notebook 02 with ``FIRMWARE = "simavr"``: the data-set rig's stage follows the compiled
    sketch's STEP/DIR pins; every sample lands, its stage position is the commanded one, and the
    frames and the measured force follow the stage."""
    import numpy as np

    from cflab.acquisition import AcquisitionPlan
    from cflab.dataset import load_dataset
    from cflab.experiments.bench_control import acquire_on_bench

    plan = AcquisitionPlan(n_samples=12, microsteps_per_sample=300)
    acquire_on_bench(tmp_path / "ds", plan, seed=0, firmware="simavr")
    ds = load_dataset(tmp_path / "ds")
    t = ds.table
    assert len(ds) == 12
    steps = np.round(t["stage_m"].to_numpy() / t["stage_m"].iloc[0]).astype(int)
    assert steps.tolist() == list(range(1, 13))  # 300, 600, ... micro-steps
    f = np.hypot(ds.forces_N[:, 0], ds.forces_N[:, 1])  # the DAQ driver's (no truth on a bench)
    assert f[-1] > f[0] + 0.05  # the stage pushed the catheter: the twin followed the pins
    first, last = ds.read_image(0).astype(float), ds.read_image(11).astype(float)
    assert np.mean(np.abs(last - first) > 20) > 1e-3  # and the camera saw it
