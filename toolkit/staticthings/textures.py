"""Textures: built-in procedural ones (seamlessly tileable) and photos from a --textures folder.

Procedural textures mix multi-octave value noise, stripes, checkers, periodic gradients and dots
through random colour palettes, always with some fine-grained noise on top, so that every
surface has the kind of detail SIFT-style matching (and a depth network) can latch onto.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.staticthings.files import list_input_files

TEXTURE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp")


# ---------------------------------------------------------------------------------------------
# procedural


_FREQ: dict[int, np.ndarray] = {}


def _freq_radius(size: int) -> np.ndarray:
    """|frequency| in cycles per texture on the rfft2 grid of a size×size image (cached)."""
    if size not in _FREQ:
        fy = np.fft.fftfreq(size, 1.0 / size).astype(np.float32)[:, None]
        fx = np.fft.rfftfreq(size, 1.0 / size).astype(np.float32)[None, :]
        _FREQ[size] = np.sqrt(fx * fx + fy * fy)
    return _FREQ[size]


def fractal_noise(rng: np.random.Generator, size: int, base_cells: int = 4,
                  octaves: int = 6, persistence: float = 0.55) -> np.ndarray:
    """Multi-octave noise in [0, 1] of shape (size, size), seamlessly tileable: synthesised in
    the frequency domain (random phases, amplitude falling by `persistence` per octave from
    `base_cells` cycles per texture over `octaves` octaves), so it is periodic by construction."""
    from scipy import fft

    f = _freq_radius(size)
    lo, hi = base_cells / 2.0, min(base_cells * 2.0 ** octaves, size / 2.0)
    band = (f >= lo) & (f <= hi)
    # per-mode amplitude: an octave holds 4× the modes of the one below, so falling by
    # `persistence` per octave in total means f^(log2(persistence) - 1) per mode
    amp = np.zeros(f.shape, np.float32)
    amp[band] = f[band] ** np.float32(np.log2(persistence) - 1.0)
    phase = rng.random(f.shape, dtype=np.float32) * np.float32(2 * np.pi)
    spec = np.empty(f.shape, np.complex64)
    spec.real = amp * np.cos(phase)
    spec.imag = amp * np.sin(phase)
    out = fft.irfft2(spec, s=(size, size), workers=1).astype(np.float32)
    m, sd = float(out.mean()), float(out.std())
    return np.clip((out - m) / (4.0 * max(sd, 1e-12)) + 0.5, 0, 1)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random colours (n, 3) in 0..1, with varied hue, saturation and brightness."""
    import cv2

    hsv = np.stack([rng.uniform(0, 180, n), rng.uniform(40, 255, n), rng.uniform(70, 255, n)], 1)
    rgb = cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0]
    return rgb.astype(np.float32) / 255.0


def _colourise(rng: np.random.Generator, field: np.ndarray, n_colours: int) -> np.ndarray:
    """Map a [0, 1] field through a random piecewise-linear palette -> (H, W, 3) in 0..1."""
    pal = _palette(rng, n_colours)
    stops = np.sort(rng.random(n_colours))
    stops = (stops - stops[0]) / max(stops[-1] - stops[0], 1e-6)
    lut = np.stack([np.interp(np.linspace(0, 1, 1024), stops, pal[:, c]) for c in range(3)], 1)
    return lut.astype(np.float32)[np.rint(field * 1023).astype(np.int32)]


def _coords(size: int) -> tuple[np.ndarray, np.ndarray]:
    a = np.arange(size, dtype=np.float32) / size
    return np.meshgrid(a, a)


def _stripes(rng, size):
    x, y = _coords(size)
    kx, ky = int(rng.integers(-12, 13)), int(rng.integers(1, 13))
    warp = fractal_noise(rng, size, 2, 3) * rng.uniform(0, 2)
    phase = 2 * np.pi * (kx * x + ky * y) + warp * 2 * np.pi
    s = 0.5 + 0.5 * np.sin(phase)
    if rng.random() < 0.5:   # hard-edged stripes
        s = (s > rng.uniform(0.3, 0.7)).astype(np.float32)
    return s


def _checkers(rng, size):
    x, y = _coords(size)
    n = int(rng.choice([2, 4, 6, 8, 12, 16]))
    return ((np.floor(x * n) + np.floor(y * n)) % 2).astype(np.float32)


def _gradient(rng, size):
    x, y = _coords(size)
    kx, ky = int(rng.integers(0, 3)), int(rng.integers(1, 3))
    return 0.5 + 0.5 * np.cos(2 * np.pi * (kx * x + ky * y) + rng.uniform(0, 2 * np.pi))


def _dots(rng, size):
    import cv2

    canvas = np.zeros((size, size), np.float32)
    n = int(rng.integers(20, 200))
    r_max = max(2, int(size * rng.uniform(0.02, 0.12)))
    for _ in range(n):
        cx, cy = rng.integers(0, size, 2)
        r = int(rng.integers(1, r_max + 1))
        val = float(rng.uniform(0.3, 1.0))
        for dx in (-size, 0, size):      # draw wrapped copies: tileable
            for dy in (-size, 0, size):
                cv2.circle(canvas, (int(cx + dx), int(cy + dy)), r, val, -1, lineType=cv2.LINE_AA)
    return canvas


def _noise_field(rng, size):
    return fractal_noise(rng, size, int(rng.choice([2, 4, 8, 16])), 7, rng.uniform(0.45, 0.7))


_PATTERNS = (_noise_field, _stripes, _checkers, _gradient, _dots)
_APERIODIC = (_noise_field, _dots)   # no regular repetition inside the texture


def procedural_texture(rng: np.random.Generator, size: int = 512,
                       regular: bool = True) -> np.ndarray:
    """A random tileable texture (size, size, 3) uint8 RGB. `regular=False` leaves out the
    regular patterns (stripes, checkers, gradients): for large surfaces such as the background
    walls, where a repeating pattern would make feature matching ambiguous."""
    patterns = _PATTERNS if regular else _APERIODIC
    kind = int(rng.integers(len(patterns)))
    base = _colourise(rng, patterns[kind](rng, size), int(rng.integers(2, 6)))
    # a second layer, multiplied or mixed in, for variety
    if rng.random() < 0.7:
        other = _colourise(rng, patterns[int(rng.integers(len(patterns)))](rng, size), 3)
        mask = fractal_noise(rng, size, int(rng.choice([2, 4, 8])), 4)[..., None]
        if rng.random() < 0.5:
            base = base * (0.4 + 0.6 * other)
        else:
            base = base * (1 - mask) + other * mask
    # fine detail everywhere (high octaves of noise), so no surface is flat to a feature detector
    detail = fractal_noise(rng, size, int(rng.choice([32, 64])), 3, 0.6)
    base = base * (0.7 + 0.6 * detail[..., None])
    return np.clip(base * 255 + 0.5, 0, 255).astype(np.uint8)


# ---------------------------------------------------------------------------------------------
# from files


def list_texture_files(folder: str | Path) -> list[Path]:
    """Image files under `folder` (recursively), sorted; UserError if there are none."""
    return list_input_files(folder, TEXTURE_SUFFIXES, "--textures", "image files")


def load_texture(path: str | Path, max_side: int) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB, downscaled so that its longer side is at most
    `max_side`. Raises ValueError naming the file when it cannot be used."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    h, w = img.shape[:2]
    if min(h, w) < 8:
        raise ValueError(f"{path}: image is only {w}×{h} pixels (need at least 8×8)")
    if max(h, w) > max_side:
        s = max_side / max(h, w)
        img = cv2.resize(img, (max(8, round(w * s)), max(8, round(h * s))), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img[:, :, ::-1])
