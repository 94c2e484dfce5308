"""Tests of cflab.sim.render: the synthetic rig frame."""

import dataclasses

import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from cflab.sim.render import RenderExtras, RigRenderer, SceneConfig

LENGTH_M = 0.065
FACE_Q = np.array([0.075, 0.0])  # sensor face 10 mm beyond the straight tip, facing −X
FACE_N = np.array([-1.0, 0.0])  # block lies on the −n side, i.e. at X > 0.075


def straight(n: int = 66) -> np.ndarray:
    return np.stack([np.linspace(0.0, LENGTH_M, n), np.zeros(n)], axis=-1)


def arc(curvature_per_m: float = 12.0, n: int = 120) -> np.ndarray:
    s = np.linspace(0.0, LENGTH_M, n)
    k = curvature_per_m
    return np.stack([np.sin(k * s) / k, (1.0 - np.cos(k * s)) / k], axis=-1)


@pytest.fixture(scope="module")
def renderer() -> RigRenderer:
    return RigRenderer(SceneConfig(), seed=3)


@pytest.fixture(scope="module")
def clean_renderer() -> RigRenderer:
    """Noise-free renderer (sharp edge statistics)."""
    return RigRenderer(SceneConfig(noise_std=0.0), seed=3)


@pytest.fixture(scope="module")
def frame(renderer) -> np.ndarray:
    return renderer.render(straight(), FACE_Q, FACE_N, np.random.default_rng(0))


def _profile(img: np.ndarray, centre_px: np.ndarray, direction: np.ndarray, half_px: float = 15.0):
    """Bilinear intensity samples along ``direction`` through ``centre_px`` (x right, y down)."""
    t = np.arange(-half_px, half_px + 0.25, 0.25)
    pts = centre_px[None, :] + t[:, None] * direction[None, :]
    vals = map_coordinates(img.astype(float), [pts[:, 1], pts[:, 0]], order=1)
    return t, vals


def _dark_width_px(t: np.ndarray, vals: np.ndarray, bg: float, dark: float) -> float:
    """Width of a dark band from the integrated darkness (robust to anti-aliasing)."""
    frac = np.clip((bg - vals) / (bg - dark), 0.0, 1.0)
    return float(np.sum(frac) * (t[1] - t[0]))


def test_output_dtype_and_shape(frame):
    assert frame.dtype == np.uint8
    assert frame.shape == (480, 640)


def test_determinism_and_noise(renderer):
    cl = arc()
    a = renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(42))
    b = renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(42))
    c = renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(43))
    assert a.tobytes() == b.tobytes()
    assert a.tobytes() != c.tobytes()
    diff = a.astype(float) - c.astype(float)
    # Difference of two independent noise fields: std ≈ sqrt(2)·noise_std (minus rounding).
    assert 1.5 < diff.std() < 4.0
    assert abs(diff.mean()) < 0.1
    # A second renderer built with the same seed draws the same frame.
    other = RigRenderer(SceneConfig(), seed=3)
    assert other.render(cl, FACE_Q, FACE_N, np.random.default_rng(42)).tobytes() == a.tobytes()


def test_noise_free_frame_ignores_rng(clean_renderer):
    a = clean_renderer.render(arc(), FACE_Q, FACE_N, np.random.default_rng(1))
    b = clean_renderer.render(arc(), FACE_Q, FACE_N, np.random.default_rng(2))
    assert a.tobytes() == b.tobytes()


@pytest.mark.parametrize("cl_fn", [straight, arc])
def test_shaft_dark_along_centreline_and_background_bright(renderer, cl_fn):
    cl = cl_fn()
    img = renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0))
    px = renderer.project_centreline_px(cl)
    vals = map_coordinates(img.astype(float), [px[:, 1], px[:, 0]], order=1)
    assert np.all(vals < 100)
    assert np.median(vals) < 50
    # Rows 0..200 hold only backdrop (holder ±7 mm and sensor ±20 mm sit around v = 330).
    if cl_fn is straight:
        assert img[:200].min() > 100
    # Everything dark (< 100) is catheter: within a shaft radius + 2 px of the centreline or in
    # the sheath band at the left.
    dark_v, dark_u = np.nonzero(img < 100)
    dense = np.array([np.interp(np.linspace(0, 1, 2000), np.linspace(0, 1, len(px)), px[:, i])
                      for i in range(2)]).T
    d2 = ((dark_u[:, None] - dense[None, :, 0]) ** 2
          + (dark_v[:, None] - dense[None, :, 1]) ** 2).min(axis=1)
    radius_px = 2.33e-3 / 2 * 645 / 0.152
    in_sheath = ((dark_u <= px[0, 0] + 1)
                 & (np.abs(dark_v - px[0, 1]) <= 3.0e-3 / 2 * 643 / 0.152 + 2))
    assert np.all((np.sqrt(d2) <= radius_px + 2.0) | in_sheath)


def test_shaft_width_matches_diameter(clean_renderer):
    expected_px = 2.33e-3 * 645.0 / 0.152
    for cl in (straight(), arc(12.0)):
        img = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0))
        px = clean_renderer.project_centreline_px(cl)
        widths = []
        for i in range(len(cl) // 5, len(cl) * 4 // 5, 7):
            tangent = px[i + 1] - px[i - 1]
            tangent /= np.linalg.norm(tangent)
            normal = np.array([-tangent[1], tangent[0]])
            t, vals = _profile(img, px[i], normal)
            bg = float(np.median(np.concatenate([vals[:8], vals[-8:]])))
            widths.append(_dark_width_px(t, vals, bg, dark=float(vals.min())))
            # Threshold width agrees too.
            thr_width = float(np.sum(vals < 0.5 * (bg + vals.min())) * (t[1] - t[0]))
            assert thr_width == pytest.approx(expected_px, rel=0.15)
        assert np.median(widths) == pytest.approx(expected_px, rel=0.15)


def test_edges_are_anti_aliased(clean_renderer):
    cl = arc(9.0)
    img = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0))
    px = clean_renderer.project_centreline_px(cl)
    radius_px = 2.33e-3 / 2 * 645.0 / 0.152
    intermediate = []
    for i in range(10, len(cl) - 10, 3):
        tangent = px[i + 1] - px[i - 1]
        tangent /= np.linalg.norm(tangent)
        normal = np.array([-tangent[1], tangent[0]])
        for side in (-1.0, 1.0):
            edge = px[i] + side * radius_px * normal
            u, v = np.round(edge).astype(int)
            patch = img[v - 2:v + 3, u - 2:u + 3].astype(float)
            lo, hi = patch.min(), patch.max()
            assert hi - lo > 100  # the patch straddles the edge
            frac = (patch - lo) / (hi - lo)
            intermediate.append(np.any((frac > 0.05) & (frac < 0.95)))
    # Practically every edge neighbourhood contains a partially covered pixel.
    assert np.mean(intermediate) > 0.9
    # And many distinct grey levels occur in the edge band (not a binary mask).
    band = img[(img > 45) & (img < 160)]
    assert np.unique(band).size > 30


def test_straight_rod_span(renderer):
    px = renderer.project_centreline_px(straight())
    span = px[-1, 0] - px[0, 0]
    assert 250 <= span <= 300
    np.testing.assert_allclose(px[0], renderer.config.base_px, atol=1e-6)
    img = renderer.render(straight(), FACE_Q, FACE_N, np.random.default_rng(0))
    row = img[int(round(px[0, 1]))].astype(float)
    dark_cols = np.nonzero(row < 100)[0]
    # Dark from the left border continuously to the tip cap (tip + radius).
    tip_u = px[-1, 0] + 2.33e-3 / 2 * 645.0 / 0.152
    assert dark_cols[0] == 0
    assert np.all(np.diff(dark_cols) == 1)
    assert abs(dark_cols[-1] - tip_u) <= 1.5


def test_dark_centroid_follows_ground_truth(clean_renderer):
    cl = straight(200)
    img = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0)).astype(float)
    px = clean_renderer.project_centreline_px(cl)
    errors = []
    for u in range(80, 280, 10):
        v_true = np.interp(u, px[:, 0], px[:, 1])
        v0 = int(round(v_true))
        col = img[v0 - 12:v0 + 13, u]
        bg = np.median(np.concatenate([col[:4], col[-4:]]))
        w = np.clip(bg - col, 0, None)
        v_est = v0 - 12 + np.sum(w * np.arange(col.size)) / np.sum(w)
        errors.append(v_est - v_true)
    assert np.max(np.abs(errors)) < 0.3


def test_face_block_bright_where_expected(renderer, frame):
    cfg = renderer.config
    # Inside the block: 3..22 mm behind the face, within ±15 mm along it.
    inside = np.array([[FACE_Q[0] + d, y] for d in (3e-3, 10e-3, 22e-3)
                       for y in (-15e-3, 0.0, 15e-3)])
    uv = renderer.project_centreline_px(inside)
    vals = map_coordinates(frame.astype(float), [uv[:, 1], uv[:, 0]], order=1)
    assert np.all(vals > 130)
    assert np.all(np.abs(vals - cfg.sensor_grey) < 30)
    # The face edge is where the face line projects: backdrop just in front (+n side), block behind.
    edge = renderer.project_centreline_px(np.array([[FACE_Q[0], 0.01]]))[0]
    t, prof = _profile(frame, edge, np.array([1.0, 0.0]), half_px=8)
    before, after = prof[t < -2].mean(), prof[t > 2].mean()
    assert before - after > 10  # backdrop (≈190) is brighter than the sensor block (≈170)
    # A different face pose moves the block.
    rotated = renderer.render(straight(), [0.03, 0.03], [-0.6, -0.8], np.random.default_rng(0))
    centre_in = renderer.project_centreline_px(np.array([[0.03, 0.03]])
                                               - 10e-3 * np.array([[-0.6, -0.8]]))[0]
    assert abs(int(rotated[int(centre_in[1]), int(centre_in[0])]) - cfg.sensor_grey) < 30


def test_sheath_visible_from_left_border_to_base(renderer, frame):
    cfg = renderer.config
    base_u, base_v = cfg.base_px
    sheath = frame[int(base_v) - 1:int(base_v) + 2, 0:int(base_u) - 2].astype(float)
    assert sheath.max() < 100
    shaft = frame[int(base_v) - 1:int(base_v) + 2, int(base_u) + 20:int(base_u) + 200].astype(float)
    assert sheath.mean() > shaft.mean() + 10  # sheath slightly lighter than the shaft
    # Sheath is wider than the shaft (3.0 mm vs 2.33 mm).
    t, p_sheath = _profile(frame, np.array([base_u - 20.0, base_v]), np.array([0.0, 1.0]))
    t, p_shaft = _profile(frame, np.array([base_u + 100.0, base_v]), np.array([0.0, 1.0]))
    assert np.sum(p_sheath < 100) > np.sum(p_shaft < 100)
    # Holder block (above/below the sheath, left of the base) is clearly brighter than the shaft.
    holder_uv = renderer.project_centreline_px(np.array([[-6e-3, 4.5e-3], [-6e-3, -4.5e-3]]))
    hv = map_coordinates(frame.astype(float), [holder_uv[:, 1], holder_uv[:, 0]], order=1)
    assert np.all(hv > 100) and np.all(hv > shaft.mean() + 80)


def test_tip_electrode_grey_differs(clean_renderer):
    cfg = clean_renderer.config
    cl = straight(200)
    img = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0)).astype(float)
    tip_uv = clean_renderer.project_centreline_px(np.array([[LENGTH_M - 2e-3, 0.0]]))[0]
    body_uv = clean_renderer.project_centreline_px(np.array([[LENGTH_M - 10e-3, 0.0]]))[0]
    tip_val = img[int(round(tip_uv[1])), int(round(tip_uv[0]))]
    body_val = img[int(round(body_uv[1])), int(round(body_uv[0]))]
    assert tip_val < 100
    assert tip_val - body_val == pytest.approx(cfg.tip_grey - cfg.shaft_grey, abs=6)


def test_extras_blobs_and_lighting(clean_renderer):
    cl = straight()
    plain = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0)).astype(float)
    extras = {"blobs": [((500.0, 80.0), 12.0, 30.0)], "lighting_gradient": (0.3, 0.0)}
    img = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0),
                                extras=extras).astype(float)
    assert img[80, 500] < 60 and plain[80, 500] > 100
    assert img[80, 530] > 100  # outside the blob
    ratio = img[20:60, :] / plain[20:60, :]
    assert ratio[:, -20:].mean() > ratio[:, :20].mean() + 0.2
    same = clean_renderer.render(cl, FACE_Q, FACE_N, np.random.default_rng(0),
                                 extras=RenderExtras())
    assert np.array_equal(same, plain.astype(np.uint8))


def test_distortion_applied_in_render():
    # Put the base near the top-left corner: the straight rod image bends (barrel/pincushion).
    r = RigRenderer(SceneConfig(base_px=(20.0, 30.0), noise_std=0.0), seed=0)
    cl = straight(200) * [2.2, 1.0]  # 143 mm: across the whole image width
    px = r.project_centreline_px(cl)
    inside = (px[:, 0] > 2) & (px[:, 0] < 637)
    px = px[inside]
    chord = px[-1] - px[0]
    normal = np.array([-chord[1], chord[0]]) / np.linalg.norm(chord)
    assert np.abs((px - px[0]) @ normal).max() > 0.5
    img = r.render(cl, [0.3, 0.0], [-1.0, 0.0], np.random.default_rng(0)).astype(float)
    vals = map_coordinates(img, [px[:, 1], px[:, 0]], order=1)
    assert np.all(vals < 100)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"distance_m": 0.0}, "distance_m"),
        ({"shaft_diameter_m": -1e-3}, "shaft_diameter_m"),
        ({"noise_std": -1.0}, "noise_std"),
        ({"shaft_grey": 300.0}, "shaft_grey"),
        ({"vignetting": 1.0}, "vignetting"),
        ({"base_px": (1.0, float("nan"))}, "base_px"),
        ({"edge_width_px": 0.1}, "edge_width_px"),
        ({"camera": "c920"}, "camera"),
    ],
)
def test_scene_config_validation_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        SceneConfig(**kwargs)


def test_scene_config_is_frozen():
    cfg = SceneConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.distance_m = 0.2  # type: ignore[misc]


def test_render_input_validation(renderer):
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match="face_normal"):
        renderer.render(straight(), FACE_Q, [0.0, 0.0], rng)
    with pytest.raises(ValueError, match="centreline_m"):
        renderer.render(np.zeros((1, 2)), FACE_Q, FACE_N, rng)
    with pytest.raises(ValueError, match="blobs"):
        renderer.render(straight(), FACE_Q, FACE_N, rng,
                        extras={"blobs": [((1.0, 2.0), -1.0, 10.0)]})


def test_polyline_distance_exact_against_brute_force():
    from cflab.sim._raster import _polyline_distance, _resample_polyline

    dense, s = _resample_polyline(arc(20.0, 40), 0.3e-3)
    rng = np.random.default_rng(5)
    k = rng.integers(0, len(dense), 3000)
    q = dense[k] + rng.normal(scale=1.5e-3, size=(3000, 2))
    d_fast, s_fast = _polyline_distance(q, dense, s)  # KD-tree hint
    a, b = dense[:-1], dense[1:]
    ab = b - a
    t = np.clip(np.einsum("nij,ij->ni", q[:, None, :] - a[None], ab)
                / np.einsum("ij,ij->i", ab, ab), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    d_all = np.linalg.norm(q[:, None, :] - foot, axis=-1)
    np.testing.assert_allclose(d_fast, d_all.min(axis=1), rtol=0, atol=1e-12)
    j = d_all.argmin(axis=1)
    s_ref = s[j] + t[np.arange(len(q)), j] * np.linalg.norm(ab[j], axis=1)
    np.testing.assert_allclose(s_fast, s_ref, rtol=0, atol=1e-9)


def test_fast_shaft_path_matches_kdtree_path():
    fast = RigRenderer(SceneConfig(noise_std=0.0), seed=1)
    slow = RigRenderer(SceneConfig(noise_std=0.0), seed=1)
    slow._use_dt_labels = False
    for cl in (straight(), arc(12.0), arc(30.0, 300)):
        a = fast.render(cl, FACE_Q, FACE_N, np.random.default_rng(0)).astype(int)
        b = slow.render(cl, FACE_Q, FACE_N, np.random.default_rng(0)).astype(int)
        assert np.abs(a - b).max() <= 1
