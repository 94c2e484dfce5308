"""ATI calibration files: UserAxis and Axis/BasicTransform variants, units, named errors."""

from __future__ import annotations

import numpy as np
import pytest

from cflab.devices.ftsensor import synthetic_mini40_calibration
from cflab.hardware.ati import ATICalibrationError, load_ati_calibration, write_ati_calibration

from .conftest import REPO

FIX = REPO / "tests" / "fixtures"
TRUE = synthetic_mini40_calibration().matrix


def test_user_axis_file_gives_the_matrix_in_si():
    ati = load_ati_calibration(FIX / "ati_FT99999.cal")
    assert ati.source == "UserAxis" and ati.serial == "FT99999" and ati.body_style == "Mini40"
    np.testing.assert_allclose(ati.calibration.matrix, TRUE, rtol=1e-8, atol=1e-9)
    assert ati.max_loads[:3] == pytest.approx((20, 20, 60)) and ati.max_loads[3] == pytest.approx(1)
    assert ati.output_range_V == 20 and ati.bipolar


def test_basic_matrix_file_with_transform_and_imperial_units_gives_the_same():
    ati = load_ati_calibration(FIX / "ati_FT99999_basic.cal")  # Axis/scale, Dz = 5 in, lbf, lbf-in
    assert ati.source == "Axis"
    np.testing.assert_allclose(ati.calibration.matrix, TRUE, rtol=1e-7, atol=1e-8)


def test_basic_transform_is_atis_tool_transform(tmp_path):
    """Axis rows + BasicTransform Dz: torques about the moved origin, T' = T + F x d (ATI TTM)."""
    cal = synthetic_mini40_calibration()
    p = write_ati_calibration(tmp_path / "t.cal", cal, basic_dz=0.0, user_axis=False,
                              torque_units="N-m", dist_units="m")
    text = p.read_text().replace('Dz="0"', 'Dz="0.01"')
    p.write_text(text)
    m = load_ati_calibration(p).calibration.matrix
    d = np.array([0, 0, 0.01])
    expected = TRUE.copy()
    expected[3:] = TRUE[3:] + np.cross(TRUE[:3].T, d).T
    np.testing.assert_allclose(m, expected, rtol=1e-8, atol=1e-9)


def _write(tmp_path, text, name="bad.cal"):
    p = tmp_path / name
    p.write_text(text)
    return p


GOOD = (FIX / "ati_FT99999.cal").read_text()


@pytest.mark.parametrize("mutate, match", [
    (lambda s: s.replace("</FTSensor>", ""), r"not a well-formed XML"),
    (lambda s: s.replace("FTSensor", "Sensor"), r"<Sensor>: root element must be <FTSensor>"),
    (lambda s: s.replace('NumGages="6"', 'NumGages="5"'),
     r"<FTSensor>: NumGages=5: the DAQ driver reads 6"),
    (lambda s: s.replace('NumGages="6"', ''), r"missing attribute 'NumGages'"),
    (lambda s: s.replace('<UserAxis Name="Tz"', '<UserAxis Name="Fx"'),
     r"<Calibration/UserAxis>: need exactly one UserAxis for each of"),
    (lambda s: s.replace('TorqueUnits="N-mm"', 'TorqueUnits="furlong"'), r"TorqueUnits='furlong'"),
    (lambda s: s.replace('GainMultiplier="1"', 'GainMultiplier="2"'), r"GainMultiplier=2"),
])
def test_malformed_files_raise_named_errors(tmp_path, mutate, match):
    p = _write(tmp_path, mutate(GOOD))
    with pytest.raises(ATICalibrationError, match=match) as exc:
        load_ati_calibration(p)
    assert "bad.cal" in str(exc.value) and isinstance(exc.value, ValueError)


def test_wrong_channel_count_in_a_row(tmp_path):
    lines = GOOD.splitlines()
    i = next(k for k, line in enumerate(lines) if '<UserAxis Name="Fy"' in line)
    a = lines[i].index('values="') + len('values="')
    lines[i] = lines[i][:a] + lines[i][a:].split(" ", 1)[1]  # drop the first value: 5 gauges
    p = _write(tmp_path, "\n".join(lines))
    with pytest.raises(ATICalibrationError,
                       match=r'<UserAxis Name="Fy">: holds 5 values but .*NumGages=6'):
        load_ati_calibration(p)


def test_missing_file_and_singular_matrix(tmp_path):
    with pytest.raises(ATICalibrationError, match=r"nope\.cal: cannot read"):
        load_ati_calibration(tmp_path / "nope.cal")
    lines = GOOD.splitlines()
    fx = next(line for line in lines if '<UserAxis Name="Fx"' in line)
    vals = fx.split('values="')[1].split('"')[0]
    text = "\n".join(line if '<UserAxis Name="Fy"' not in line
                     else line.split('values="')[0] + f'values="{vals}" max="20"/>'
                     for line in lines)
    with pytest.raises(ATICalibrationError, match=r"Calibration/UserAxis.*singular"):
        load_ati_calibration(_write(tmp_path, text))
