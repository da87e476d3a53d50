"""The reference initial pile of SPEC §2 and its seeded Perlin noise."""

from __future__ import annotations

import math

import numpy as np
from wlplan.models.errors import InputError
from wlplan.models.heightfield import CELL, Heightfield
from wlplan.models.repose import relax
from wlplan.models.scenario import MAP_X, MAP_Y

# Pile body: a trapezoidal prism with its long axis along x and its front face
# toward -y (SPEC §2). The toe rectangle extends beyond the dig region on both
# sides so the face inside the region is straight; the left end (toe at x = -6 m) gives
# the pile corners that tests and users can dig at.
PILE_HEIGHT = 1.8  # m (SPEC §2)
FACE_ANGLE_DEG = 30.0  # degrees, all four faces (SPEC §2 fixes the front one)
TOE_X = (-6.0, 12.0)  # m, x extent of the pile's footprint at ground level
TOE_Y = (1.0, 10.0)  # m, y extent; the front toe runs along y = 1.0 m

# Perlin noise (Perlin 1985), two octaves. Amplitude and scale are chosen so the
# face stays a face (relief ≈ ±0.1 m, i.e. ~5 % of the pile height, wavelength
# ≈ bucket width) but every seed gives the bucket a different local shape.
NOISE_AMPLITUDE = 0.10  # m, peak amplitude of the first octave
NOISE_SCALE = 2.0  # m, lattice spacing of the first octave
NOISE_OCTAVES = 2  # each further octave: half the scale, half the amplitude
NOISE_FADE_IN = 0.3  # m of pile height over which noise fades in, so the ground stays flat


def perlin(x: np.ndarray, y: np.ndarray, *, scale: float, seed: int) -> np.ndarray:
    """2-D gradient noise at world points (x, y) [m], values in about [-0.7, 0.7].

    ``x`` and ``y`` broadcast together; the lattice spacing is ``scale`` metres.
    """
    rng = np.random.default_rng(seed)
    u, v = np.asarray(x) / scale, np.asarray(y) / scale
    u, v = np.broadcast_arrays(u, v)
    i0 = np.floor(u).astype(np.int64)
    j0 = np.floor(v).astype(np.int64)
    fu, fv = u - i0, v - j0
    ni = int(i0.max() - i0.min()) + 2
    nj = int(j0.max() - j0.min()) + 2
    ang = rng.uniform(0.0, 2.0 * math.pi, size=(nj, ni))
    gx, gy = np.cos(ang), np.sin(ang)
    ii, jj = i0 - i0.min(), j0 - j0.min()

    def dot(di: int, dj: int) -> np.ndarray:
        return gx[jj + dj, ii + di] * (fu - di) + gy[jj + dj, ii + di] * (fv - dj)

    def fade(t: np.ndarray) -> np.ndarray:
        return t * t * t * (t * (t * 6 - 15) + 10)

    su, sv = fade(fu), fade(fv)
    n0 = dot(0, 0) + su * (dot(1, 0) - dot(0, 0))
    n1 = dot(0, 1) + su * (dot(1, 1) - dot(0, 1))
    return n0 + sv * (n1 - n0)


def prism(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Noise-free trapezoidal prism height [m] at world points (x, y) [m]."""
    slope = math.tan(math.radians(FACE_ANGLE_DEG))
    dist_in = np.minimum.reduce(
        [x - TOE_X[0], TOE_X[1] - x, y - TOE_Y[0], TOE_Y[1] - y]
    )  # distance inside the footprint to its nearest edge
    return np.clip(dist_in * slope, 0.0, PILE_HEIGHT)


def reference_pile(seed: int | None, *, relax_to_repose: bool = True) -> Heightfield:
    """The reference initial pile H_1 of SPEC §2 for ``seed`` (0–9 are "the ten piles").

    ``seed=None`` gives the noise-free nominal pile. The noisy surface is relaxed
    to the 32° angle of repose, since gravel cannot stand steeper.
    """
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or seed < 0):
        raise InputError(f"pile seed must be an integer >= 0, got {seed!r}")
    nx = round((MAP_X[1] - MAP_X[0]) / CELL)
    ny = round((MAP_Y[1] - MAP_Y[0]) / CELL)
    x = MAP_X[0] + CELL * (np.arange(nx) + 0.5)
    y = MAP_Y[0] + CELL * (np.arange(ny) + 0.5)
    X, Y = np.meshgrid(x, y)
    z = prism(X, Y)
    if seed is not None:
        noise = np.zeros_like(z)
        for k in range(NOISE_OCTAVES):
            noise += (0.5**k) * perlin(X, Y, scale=NOISE_SCALE * 0.5**k, seed=seed * 97 + k)
        # Perlin values peak near ±0.7; normalise so the first octave peaks at the amplitude.
        z = z + (NOISE_AMPLITUDE / 0.7) * noise * np.clip(z / NOISE_FADE_IN, 0.0, 1.0)
        z = np.maximum(z, 0.0)
    if relax_to_repose:
        z, _ = relax(z, cell=CELL)
    return Heightfield(z.astype(np.float32), (float(x[0]), float(y[0])), CELL)
