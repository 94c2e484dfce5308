"""A data set "made by other software": its own mechanics, its own renderer, no cflab import.

Used to test cflab's estimators on a user's folder (issue 16). Mechanics: a linear elastica
solved by shooting with ``scipy.integrate.solve_ivp`` (RK45, tight tolerances) on the unknown
base moment (``scipy.optimize.brentq``). Renderer: OpenCV anti-aliased thick polyline (round
caps) of the shaft over a smoothed-noise textured background with a lighting gradient and
sensor noise, at ``px_per_m`` in an undistorted fronto-parallel view. Output in cflab's
data-set layout (``forces.csv`` with measured and true forces, ``images/``) plus the simple
``geometry.json`` of the issue (no diameter, no contact)::

    python tools/other_software_dataset.py OUT [--n 2000] [--seed 0]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import cv2
import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

GEOMETRY = {"px_per_m": 4500.0, "base_px": [0.0, 140.0], "base_angle_rad": 0.0,
            "length_m": 0.060, "ei_Nm2": 4.3e-4}
SIZE = (360, 300)  # w, h
DIAMETER_M = 2.3e-3


def elastica(fx: float, fy: float, length: float, ei: float, n: int = 121) -> np.ndarray:
    """(n, 2) centreline of the clamped linear elastica under a dead tip force (shooting)."""
    def rhs(s, z):
        th, m, x, y = z
        return [m / ei, fx * np.sin(th) - fy * np.cos(th), np.cos(th), np.sin(th)]

    def end_moment(m0):
        sol = solve_ivp(rhs, (0, length), [0.0, m0, 0.0, 0.0], rtol=1e-10, atol=1e-13)
        return sol.y[1, -1]

    if fx == 0 and fy == 0:
        return np.stack([np.linspace(0, length, n), np.zeros(n)], axis=1)
    guess = fy * length
    lo, hi = guess - 0.05 * abs(guess) - 1e-6, guess + 0.05 * abs(guess) + 1e-6
    for _ in range(60):  # bracket the root next to the small-deflection guess
        if end_moment(lo) * end_moment(hi) < 0:
            break
        lo, hi = lo - 0.2 * (hi - lo), hi + 0.2 * (hi - lo)
    m0 = brentq(end_moment, lo, hi, xtol=1e-14)
    sol = solve_ivp(rhs, (0, length), [0.0, m0, 0.0, 0.0], rtol=1e-10, atol=1e-13,
                    t_eval=np.linspace(0, length, n))
    return sol.y[2:4].T


def background(rng) -> np.ndarray:
    w, h = SIZE
    tex = cv2.GaussianBlur(rng.standard_normal((h, w)).astype(np.float32), (0, 0), 6)
    tex /= tex.std() + 1e-9
    u = np.linspace(-0.5, 0.5, w)[None, :]
    return 175.0 + 10.0 * tex + 25.0 * u + 0 * np.zeros((h, 1))


def render(centre_m: np.ndarray, bg: np.ndarray, rng) -> np.ndarray:
    g = GEOMETRY
    px = np.stack([g["base_px"][0] + centre_m[:, 0] * g["px_per_m"],
                   g["base_px"][1] - centre_m[:, 1] * g["px_per_m"]], axis=1)
    px = np.vstack([[px[0, 0] - 20.0, px[0, 1]], px])  # the shaft enters from the border
    shift = 4
    pts = np.round(px * (1 << shift)).astype(np.int32)
    mask = np.zeros(bg.shape, np.uint8)
    thick = int(round(DIAMETER_M * g["px_per_m"]))
    cv2.polylines(mask, [pts], False, 255, thick, cv2.LINE_AA, shift)
    a = mask.astype(np.float32) / 255.0
    img = bg * (1 - a) + 40.0 * a + rng.normal(0, 2.0, bg.shape)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)


def make(out, n: int = 2000, seed: int = 0, noise_N: float = 0.003) -> Path:
    out = Path(out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    bg = background(rng)
    g = GEOMETRY
    rows = []
    for i in range(n):
        ang = np.deg2rad(rng.uniform(110.0, 160.0))
        mag = rng.uniform(0.0, 0.30)
        f = (mag * np.cos(ang), mag * np.sin(ang))
        c = elastica(f[0], f[1], g["length_m"], g["ei_Nm2"])
        name = f"images/{i:06d}.png"
        cv2.imwrite(str(out / name), render(c, bg, rng))
        meas = np.asarray(f) + rng.normal(0, noise_N, 2)
        rows.append([i, name, f"{meas[0]:.6f}", f"{meas[1]:.6f}", f"{f[0]:.6f}", f"{f[1]:.6f}"])
    with open(out / "forces.csv", "w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(["index", "image", "fx_N", "fy_N", "fx_true_N", "fy_true_N"])
        wr.writerows(rows)
    (out / "geometry.json").write_text(json.dumps(g, indent=2) + "\n")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(make(a.out, a.n, a.seed))
