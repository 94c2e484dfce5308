"""ArUco parallelism check on rendered marker scenes of known tilt."""

from __future__ import annotations

import numpy as np
import pytest

from cflab.camera import CameraModel
from cflab.sim.targets import render_marker_scene
from cflab.vision.aruco import MarkerNotFoundError, check_parallel, draw_parallel_check
from cflab.vision.calibration import CameraCalibration

CAM = CameraModel.thesis_c920()


@pytest.mark.parametrize("tilt", [(0, 0), (2, 0), (5, 0), (0, 10), (12, 12), (20, 0), (0, 25),
                                  (30, 0)])
def test_tilt_recovered_within_1_deg(tilt):
    sc = render_marker_scene(CAM, tilt_deg=tilt, rng=np.random.default_rng(sum(tilt)))
    r = check_parallel(sc.image, CAM, sc.marker_length_m, dictionary="DICT_4X4_50",
                       tolerance_deg=1.0)
    assert sorted(r.ids.tolist()) == [0, 1, 2, 3]
    assert abs(r.tilt_deg - sc.tilt_deg) < 1.0
    assert np.all(np.abs(r.tilts_deg - sc.tilt_deg) < 1.5)
    assert r.passed == (r.tilt_deg <= 1.0)
    assert r.rvecs.shape == (4, 3) and r.tvecs_m.shape == (4, 3)
    assert np.allclose(np.linalg.norm(r.tvecs_m, axis=1), 0.152, atol=0.02)
    assert len(r.to_pandas()) == 4


def test_tolerance_decides_pass_fail_and_calibration_input():
    sc = render_marker_scene(CAM, tilt_deg=(8, 0), rng=np.random.default_rng(1),
                             dictionary="DICT_6X6_250", marker_ids=(23, 40))
    cal = CameraCalibration.from_opencv(CAM.camera_matrix, CAM.dist_coeffs, CAM.image_size, 0.05)
    loose = check_parallel(sc.image, cal, sc.marker_length_m, dictionary="DICT_6X6_250",
                           tolerance_deg=10)
    tight = check_parallel(sc.image, cal, sc.marker_length_m, dictionary="DICT_6X6_250",
                           tolerance_deg=2)
    assert loose.passed and not tight.passed
    assert "FAIL" in tight.summary()
    vis = draw_parallel_check(sc.image, tight, cal)
    assert vis.shape == (480, 640, 3)


def test_no_marker_is_a_clear_error():
    blank = np.full((480, 640), 200, np.uint8)
    with pytest.raises(MarkerNotFoundError, match="no ArUco marker of DICT_4X4_50"):
        check_parallel(blank, CAM, 0.02)
    sc = render_marker_scene(CAM, rng=np.random.default_rng(0))
    with pytest.raises(MarkerNotFoundError, match="ids \\[42\\].*found other ids"):
        check_parallel(sc.image, CAM, 0.02, ids=(42,))
    with pytest.raises(ValueError, match="marker_length_m"):
        check_parallel(sc.image, CAM, -1)
