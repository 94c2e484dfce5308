"""XL430-W250 driver through the real dynamixel_sdk against an emulated Protocol 2.0 bus on a
pty."""

from __future__ import annotations

import math
import random

import pytest

from cflab.config import ServoConfig, ServosConfig
from cflab.hardware.dynamixel import (
    DynamixelBus,
    DynamixelServo,
    ServoError,
    ServoLimitError,
    open_servos,
)
from cflab.hardware.emulators.dynamixel_bus import EmulatedDynamixel, _stuff, _unstuff, dxl_crc16

sdk = pytest.importorskip("dynamixel_sdk")


@pytest.fixture
def bus():
    emu = EmulatedDynamixel(ids=(1, 2), speed_ticks_s=20000.0)
    b, servos = open_servos(ServosConfig(port=emu.port,
                                         roll=ServoConfig(id=1, min_rad=-1.0, max_rad=1.0),
                                         knob=ServoConfig(id=2, min_rad=-0.5, max_rad=0.8)))
    yield emu, b, servos
    b.close()
    emu.close()


def test_crc_and_stuffing_match_the_sdk():
    ph = sdk.PacketHandler(2.0)
    rng = random.Random(0)
    for _ in range(20):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 60)))
        assert dxl_crc16(data) == ph.updateCRC(0, list(data), len(data))
    body = bytes([0x03, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x01])
    assert _stuff(body) == bytes([0x03, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0xFD, 0x01])
    assert _unstuff(_stuff(body)) == body
    # the SDK's own stuffing of a packet with FF FF FD in its parameters
    pkt = [0xFF, 0xFF, 0xFD, 0x00, 1, 9, 0, 0x03, 0x74, 0x00, 0xFF, 0xFF, 0xFD, 0x01, 0, 0]
    out = ph.addStuffing(pkt)
    assert bytes(out[7:-2]) == _stuff(bytes(pkt[7:-2]))


def test_configure_writes_limits_and_mode(bus):
    emu, _, servos = bus
    assert emu.value(1, 11, 1) == 3  # position control
    lo, hi = emu.value(1, 52, 4), emu.value(1, 48, 4)
    assert (lo == math.ceil(2048 - 1.0 / (2 * math.pi / 4096))
            and hi == math.floor(2048 + 1.0 / (2 * math.pi / 4096)))
    assert emu.value(2, 48, 4) == math.floor(2048 + 0.8 * 4096 / (2 * math.pi))
    assert not servos["roll"].torque_enabled


def test_torque_goal_and_present_position_in_radians(bus):
    emu, _, servos = bus
    roll = servos["roll"]
    roll.torque_on()
    assert roll.torque_enabled and emu.value(1, 64, 1) == 1
    pos = roll.move_to(0.5, tol_rad=2 * math.pi / 4096)
    assert pos == pytest.approx(0.5, abs=2 * math.pi / 4096)
    assert emu.value(1, 116, 4) == round(2048 + 0.5 * 4096 / (2 * math.pi))
    assert roll.goal_rad == pytest.approx(0.5, abs=1e-3)
    roll.set_goal_rad(-0.25)
    roll.move_to(-0.25)
    assert roll.position_rad == pytest.approx(-0.25, abs=0.01)
    roll.torque_off()
    assert not roll.torque_enabled


def test_goals_outside_the_limits_are_refused_before_sending(bus):
    emu, _, servos = bus
    n = len(emu.packets)
    with pytest.raises(ServoLimitError,
                       match=r"servo 'knob' \(id 2\): goal 0\.9 rad is outside the limits"):
        servos["knob"].set_goal_rad(0.9)
    with pytest.raises(ServoLimitError):
        servos["roll"].set_goal_rad(float("nan"))
    assert len(emu.packets) == n  # nothing sent


def test_servo_refuses_a_goal_outside_its_registers(bus):
    emu, b, _ = bus
    with pytest.raises(ServoError, match=r"servo 'roll' \(id 1\).*exceeds the limit"):
        b.write4(1, 116, 4000)  # the servo's own limit registers (48/52) refuse it too


def test_hardware_error_bit_gives_a_named_servo_error(bus):
    emu, _, servos = bus
    emu.faults(1).hardware_error = 0x24  # overheating + overload
    with pytest.raises(ServoError, match=r"servo 'roll' \(id 1\) on "
                                         r".*hardware error: overheating, overload") as exc:
        servos["roll"].position_rad
    assert exc.value.error & 0x80 and exc.value.hardware_error == 0x24 and exc.value.dxl_id == 1
    servos["knob"].position_rad  # the other servo is fine


def test_result_error_gives_a_named_servo_error(bus):
    emu, _, servos = bus
    f = emu.faults(2)
    f.result_error, f.result_error_count = 1, 1  # ERRNUM_RESULT_FAIL once
    with pytest.raises(ServoError, match=r"servo 'knob' \(id 2\).*write 1 to address 64"
                                         r".*Failed to process") as exc:
        servos["knob"].torque_on()
    assert exc.value.error == 1
    servos["knob"].torque_on()  # next attempt works


def test_silent_servo_is_a_communication_error(bus):
    emu, b, _ = bus
    emu.faults(2).mute = True
    with pytest.raises(ServoError, match=r"servo 'knob' \(id 2\).*\[TxRxResult\]"):
        b.read4(2, 132)
    with pytest.raises(ServoError, match=r"servo id 9"):
        DynamixelServo(b, "", ServoConfig(id=9))


def test_missing_port_is_named(tmp_path):
    with pytest.raises(ServoError, match=r"cannot open the Dynamixel bus on .*nodev"):
        DynamixelBus(str(tmp_path / "nodev"))
