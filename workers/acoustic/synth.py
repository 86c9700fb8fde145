"""Synthesized urban sound events for training data that may be redistributed.

Each generator draws its parameters from the given ``numpy.random.Generator`` and returns a mono
float32 clip (n,) peaking at about 0.5. The physics are simple on purpose: what matters for the
classifier is the spectro-temporal signature of each class (a siren's slow or fast pitch sweep, a
horn's steady dissonant pair of harmonic tones, a shot's sub-millisecond attack and reverberant
decay, the periodic impacts of a jackhammer, an engine's low firing harmonics, a drill's whine).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.signal import butter, sosfilt


def _norm(x: np.ndarray, peak: float = 0.5) -> np.ndarray:
    m = float(np.max(np.abs(x))) if len(x) else 0.0
    return (x * (peak / m) if m > 0 else x).astype(np.float32)


def _envelope(n: int, sr: int, attack_s: float, release_s: float) -> np.ndarray:
    env = np.ones(n)
    a = max(1, min(n // 2, int(attack_s * sr)))
    r = max(1, min(n // 2, int(release_s * sr)))
    env[:a] = np.linspace(0.0, 1.0, a)
    env[n - r:] = np.linspace(1.0, 0.0, r)
    return env


def _harmonic(phase: np.ndarray, amps: np.ndarray) -> np.ndarray:
    """Sum of sin(k·phase)·amps[k−1] for k = 1..len(amps); phase (n,) in radians."""
    total = np.zeros_like(phase, dtype=np.float64)
    for k, a in enumerate(amps):
        total = total + a * np.sin((k + 1) * phase)
    return total


def _band_noise(rng: np.random.Generator, n: int, sr: int, lo: float, hi: float) -> np.ndarray:
    sos = butter(4, [max(lo, 20.0), min(hi, 0.45 * sr)], btype="band", fs=sr, output="sos")
    return sosfilt(sos, rng.standard_normal(n))


def siren(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """Wail (slow sweep), yelp (fast sweep) or hi-lo (two alternating tones), with odd harmonics."""
    n = int(duration_s * sr)
    t = np.arange(n) / sr
    kind = rng.choice(["wail", "yelp", "hilo"])
    lo, hi = rng.uniform(450, 800), rng.uniform(1100, 1700)
    if kind == "wail":
        period = rng.uniform(2.5, 6.0)
        f = lo + (hi - lo) * 0.5 * (1 - np.cos(2 * np.pi * t / period + rng.uniform(0, 2 * np.pi)))
    elif kind == "yelp":
        period = rng.uniform(0.15, 0.4)
        f = lo + (hi - lo) * ((t / period + rng.uniform()) % 1.0)
    else:
        period = rng.uniform(0.8, 1.4)
        f = np.where(((t / period + rng.uniform()) % 1.0) < 0.5, lo, lo * rng.uniform(1.25, 1.45))
    phase = 2 * np.pi * np.cumsum(f) / sr
    amps = np.array([1.0, 0.0, rng.uniform(0.2, 0.5), 0.0, rng.uniform(0.05, 0.25)])
    doppler = 1.0 + rng.uniform(-0.3, 0.3) * t / max(duration_s, 1e-3)
    return _norm(_harmonic(phase, amps) * doppler * _envelope(n, sr, 0.05, 0.1))


def car_horn(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """One or two beeps of a dissonant pair of rich harmonic tones (about a major third apart)."""
    n = int(duration_s * sr)
    t = np.arange(n) / sr
    f1 = rng.uniform(330, 520)
    f2 = f1 * rng.uniform(1.18, 1.32)
    vib = 1 + 0.004 * np.sin(2 * np.pi * rng.uniform(4, 8) * t)
    amps = 1.0 / np.arange(1, 9) ** rng.uniform(0.6, 1.2)
    x = _harmonic(2 * np.pi * f1 * np.cumsum(vib) / sr, amps) + rng.uniform(0.5, 1.0) * _harmonic(
        2 * np.pi * f2 * np.cumsum(vib) / sr, amps)
    env = _envelope(n, sr, 0.01, 0.03)
    if rng.uniform() < 0.4 and duration_s > 0.5:
        gap = slice(int(n * rng.uniform(0.4, 0.5)), int(n * rng.uniform(0.55, 0.65)))
        env[gap] = 0.0
    return _norm(x * env)


def gun_shot(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """One to three shots: an N-wave crack, a band-limited blast decaying in tens of ms, echoes and a
    reverberant tail."""
    n = int(duration_s * sr)
    out = np.zeros(n)
    shots = int(rng.choice([1, 1, 2, 3]))
    starts = np.sort(rng.uniform(0.02, max(0.03, duration_s * 0.6), size=shots))
    for s in starts:
        i = int(s * sr)
        m = n - i
        t = np.arange(m) / sr
        blast = _band_noise(rng, m, sr, rng.uniform(40, 250), rng.uniform(2000, 9000)) * np.exp(
            -t / rng.uniform(0.01, 0.1))
        crack_len = max(2, int(rng.uniform(0.0005, 0.002) * sr))
        blast[:crack_len] += np.linspace(1.0, -1.0, crack_len) * 4 * np.abs(blast[:crack_len]).max(initial=0.1)
        tail = _band_noise(rng, m, sr, 60, 3000) * np.exp(-t / rng.uniform(0.2, 1.2)) * rng.uniform(0.05, 0.3)
        shot = blast + tail
        for _ in range(int(rng.integers(1, 4))):
            d = int(rng.uniform(0.02, 0.3) * sr)
            if d < m:
                shot[d:] += rng.uniform(0.1, 0.4) * shot[: m - d]
        out[i:] += shot / max(np.abs(shot).max(), 1e-9)
    return _norm(out)


def engine_idling(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """Firing-frequency harmonics (20–60 Hz fundamental) with cycle-to-cycle jitter, plus rumble."""
    n = int(duration_s * sr)
    t = np.arange(n) / sr
    f0 = rng.uniform(20, 60) * (1 + 0.02 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0) * t))
    phase = 2 * np.pi * np.cumsum(f0) / sr
    amps = rng.uniform(0.2, 1.0, size=12) / np.arange(1, 13) ** 0.5
    x = _harmonic(phase, amps) * (1 + 0.3 * np.sin(phase / 2))
    x += rng.uniform(0.2, 0.6) * _band_noise(rng, n, sr, 40, rng.uniform(400, 1500))
    return _norm(x * _envelope(n, sr, 0.2, 0.2))


def jackhammer(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """Impacts at 12–30 Hz, each ringing damped resonances of 0.8–4 kHz, over compressor noise."""
    n = int(duration_s * sr)
    rate = rng.uniform(12, 30)
    period = int(sr / rate)
    ring = int(0.03 * sr)
    tt = np.arange(ring) / sr
    modes = rng.uniform(800, 4000, size=3)
    impact = sum(np.sin(2 * np.pi * f * tt) * np.exp(-tt / rng.uniform(0.003, 0.012)) for f in modes)
    x = np.zeros(n + ring)
    for i in range(0, n, period):
        j = i + int(rng.normal(0, 0.03) * period)
        j = min(max(j, 0), n - 1)
        x[j:j + ring] += impact * rng.uniform(0.7, 1.0)
    x = x[:n] + rng.uniform(0.05, 0.2) * _band_noise(rng, n, sr, 100, 6000)
    return _norm(x * _envelope(n, sr, 0.02, 0.05))


def drilling(rng: np.random.Generator, sr: int, duration_s: float) -> np.ndarray:
    """A motor whine (150–450 Hz with strong upper harmonics, wobbling under load) plus friction noise
    modulated at the rotation rate."""
    n = int(duration_s * sr)
    t = np.arange(n) / sr
    f0 = rng.uniform(150, 450) * (1 + rng.uniform(0.01, 0.06) * np.sin(2 * np.pi * rng.uniform(0.5, 3) * t))
    phase = 2 * np.pi * np.cumsum(f0) / sr
    amps = rng.uniform(0.3, 1.0, size=16)
    friction = _band_noise(rng, n, sr, rng.uniform(800, 2000), 9000) * (1 + 0.5 * np.sin(phase / rng.integers(1, 4)))
    x = _harmonic(phase, amps) + rng.uniform(0.3, 1.5) * friction * np.sqrt(np.mean(amps**2))
    return _norm(x * _envelope(n, sr, 0.05, 0.05))


#: Generators by class label.
GENERATORS: dict[str, Callable[[np.random.Generator, int, float], np.ndarray]] = {
    "siren": siren,
    "car_horn": car_horn,
    "gun_shot": gun_shot,
    "engine_idling": engine_idling,
    "jackhammer": jackhammer,
    "drilling": drilling,
}

#: Typical duration range of each synthesized class, seconds.
DURATIONS: dict[str, tuple[float, float]] = {
    "siren": (2.0, 4.0),
    "car_horn": (0.3, 1.5),
    "gun_shot": (0.6, 2.0),
    "engine_idling": (2.0, 4.0),
    "jackhammer": (1.0, 4.0),
    "drilling": (1.0, 4.0),
}


def coloured_noise(rng: np.random.Generator, n: int, exponent: float) -> np.ndarray:
    """Noise with power ∝ f^−exponent (0 white, 1 pink, 2 brown), unit RMS: (n,) float32."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.arange(len(spec), dtype=np.float64)
    f[0] = 1.0
    x = np.fft.irfft(spec / f ** (exponent / 2.0), n=n)
    return (x / (np.sqrt(np.mean(x**2)) + 1e-12)).astype(np.float32)
