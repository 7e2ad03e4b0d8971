"""Track irregularity: spectra (German high/low interference, FRA classes) and reproducible samples.

Spectra are one-sided, in m²/(rad/m) against the spatial frequency Ω in rad/m. Samples use the
spectral representation r(x) = Σ √(2 S(Ω_k) ΔΩ) cos(Ω_k x + φ_k) with phases from a seeded generator.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .model import Irregularity, Model

OMEGA_C, OMEGA_R, OMEGA_S = 0.8246, 0.0206, 0.4380  # rad/m, German spectra
GERMAN = {"german_low": (4.032e-7, 2.119e-7, 5.32e-8), "german_high": (1.080e-6, 6.125e-7, 1.032e-7)}
FRA_VERTICAL = {1: 1.2107, 2: 1.0181, 3: 0.6816, 4: 0.5376, 5: 0.2095, 6: 0.0339}  # cm²·rad/m
FRA_OMEGA_C = 0.8245


def german_vertical(omega: np.ndarray, level: str) -> np.ndarray:
    A_v = GERMAN[level][0]
    return A_v * OMEGA_C**2 / ((omega**2 + OMEGA_R**2) * (omega**2 + OMEGA_C**2))


def german_alignment(omega: np.ndarray, level: str) -> np.ndarray:
    A_a = GERMAN[level][1]
    return A_a * OMEGA_C**2 / ((omega**2 + OMEGA_R**2) * (omega**2 + OMEGA_C**2))


def german_cross_level(omega: np.ndarray, level: str, half_gauge: float) -> np.ndarray:
    """Cross-level as an angle, rad²/(rad/m)."""
    A_v = GERMAN[level][0]
    w2 = omega**2
    return (A_v / half_gauge**2) * OMEGA_C**2 * w2 / ((w2 + OMEGA_R**2) * (w2 + OMEGA_C**2) * (w2 + OMEGA_S**2))


def german_gauge(omega: np.ndarray, level: str) -> np.ndarray:
    A_g = GERMAN[level][2]
    w2 = omega**2
    return A_g * OMEGA_C**2 * w2 / ((w2 + OMEGA_R**2) * (w2 + OMEGA_C**2) * (w2 + OMEGA_S**2))


def fra_vertical(omega: np.ndarray, track_class: int) -> np.ndarray:
    """FRA vertical profile, converted from cm²/(rad/m) to m²/(rad/m)."""
    A_v = FRA_VERTICAL[track_class]
    return 0.25 * A_v * FRA_OMEGA_C**2 / (omega**2 * (omega**2 + FRA_OMEGA_C**2)) * 1e-4


def sample(spectrum: Callable[[np.ndarray], np.ndarray], x: np.ndarray, wavelength_min: float,
           wavelength_max: float, bands: int, rng: np.random.Generator) -> np.ndarray:
    """One realisation of a spectrum on positions x, band-limited to [wavelength_min, wavelength_max]."""
    omega_lo, omega_hi = 2 * np.pi / wavelength_max, 2 * np.pi / wavelength_min
    d_omega = (omega_hi - omega_lo) / bands
    # Random frequencies inside each band avoid the exact periodicity of an equally spaced sum.
    omega = omega_lo + (np.arange(bands) + rng.uniform(0.0, 1.0, bands)) * d_omega
    amplitude = np.sqrt(2.0 * spectrum(omega) * d_omega)
    phase = rng.uniform(0.0, 2 * np.pi, bands)
    out = np.zeros_like(np.asarray(x, float))
    for chunk in range(0, bands, 256):  # bounded memory for long profiles
        sl = slice(chunk, chunk + 256)
        out += (amplitude[sl] * np.cos(np.outer(x, omega[sl]) + phase[sl])).sum(axis=1)
    return out


@dataclass
class Profile:
    """Irregularity of both rails on a grid: vertical (up positive) and lateral (left positive), m."""

    x: np.ndarray
    vertical: dict[str, np.ndarray]
    lateral: dict[str, np.ndarray]

    def at(self, x: np.ndarray, side: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Irregularity at the contact points (side 0 left / 1 right, direction 0 vertical / 1 lateral)."""
        out = np.zeros(np.shape(x))
        for s, name in enumerate(("left", "right")):
            for d, table in enumerate((self.vertical, self.lateral)):
                sel = (side == s) & (direction == d)
                if sel.any():
                    out[sel] = np.interp(x[sel], self.x, table[name], left=0.0, right=0.0)
        return out


def _taper(x: np.ndarray, start: float, end: float, ramp: float) -> np.ndarray:
    """1 inside [start + ramp, end − ramp], a cosine ramp to 0 at start and end."""
    if ramp <= 0:
        return ((x >= start) & (x <= end)).astype(float)
    up = np.clip((x - start) / ramp, 0, 1)
    down = np.clip((end - x) / ramp, 0, 1)
    return 0.5 * (1 - np.cos(np.pi * up)) * 0.5 * (1 - np.cos(np.pi * down))


def build_profile(model: Model, half_gauge: float) -> Profile | None:
    """The irregularity of a model's track, or None when there is none."""
    irr: Irregularity = model.irregularity
    if irr.kind == "none" or model.track is None:
        return None
    track = model.track
    if irr.kind == "profile":
        x = np.asarray(irr.x, float)
        zeros = np.zeros_like(x)

        def get(name: str) -> np.ndarray:
            values = getattr(irr, name)
            return np.asarray(values, float) if values else zeros

        return Profile(x, {"left": get("vertical_left"), "right": get("vertical_right")},
                       {"left": get("lateral_left"), "right": get("lateral_right")})
    x = np.arange(track.x_min, track.x_max + 0.1, 0.1)
    rng = np.random.default_rng(irr.seed)
    # Smooth entry and exit: the profile ramps up over the first half of the lead-in (and down at the end).
    window = _taper(x, track.x_min, track.x_max, 0.5 * min(track.lead_in, track.lead_out))
    args = (x, *irr.band(), irr.bands, rng)
    if irr.kind == "fra":
        profile = sample(lambda w: fra_vertical(w, irr.fra_class), *args) * window
        zeros = np.zeros_like(x)
        return Profile(x, {"left": profile, "right": profile}, {"left": zeros, "right": zeros})
    level = irr.kind
    vertical = sample(lambda w: german_vertical(w, level), *args) * window
    cross = sample(lambda w: german_cross_level(w, level, half_gauge), *args) * window
    alignment = sample(lambda w: german_alignment(w, level), *args) * window
    gauge = sample(lambda w: german_gauge(w, level), *args) * window
    return Profile(
        x,
        {"left": vertical + half_gauge * cross, "right": vertical - half_gauge * cross},
        {"left": alignment + gauge / 2, "right": alignment - gauge / 2},
    )
