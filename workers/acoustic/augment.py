"""Signal-level augmentation and mixing: gain, shift, noise at a given SNR, time stretch, pitch shift.

All functions take and return mono float32 arrays of shape (n,); randomness comes only from the
``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import numpy as np

from workers.acoustic.audio import resample


def rms(x: np.ndarray) -> float:
    """Root mean square of (n,) samples (0 for an empty array)."""
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64)))) if len(x) else 0.0


def active_span(x: np.ndarray, sr: int, top_db: float = 30.0, frame_s: float = 0.02) -> tuple[int, int]:
    """[start, end) sample range from the first to the last 20 ms frame within top_db of the loudest.

    x (n,). Returns (0, n) when no frame stands out (or the clip is shorter than a frame).
    """
    n = max(1, int(frame_s * sr))
    k = len(x) // n
    if k == 0:
        return 0, len(x)
    energy = np.mean(np.square(x[: k * n].reshape(k, n), dtype=np.float64), axis=1)
    peak = energy.max()
    if peak <= 0:
        return 0, len(x)
    loud = np.flatnonzero(energy >= peak * 10.0 ** (-top_db / 10.0))
    return int(loud[0] * n), int(min(len(x), (loud[-1] + 1) * n))


def mix_at_snr(background: np.ndarray, event: np.ndarray, start: int, snr_db: float) -> np.ndarray:
    """Add ``event`` into ``background`` from sample ``start`` so that, over the event's own span,
    10·log10(rms(event)² / rms(background)²) = snr_db.

    background (n,), event (m,) with start + m ≤ n. Returns the mixture (n,) float32; the
    background is not modified.
    """
    if start < 0 or start + len(event) > len(background):
        raise ValueError("the event must lie inside the background")
    out = np.array(background, dtype=np.float32, copy=True)
    bg = rms(background[start:start + len(event)])
    ev = rms(event)
    if ev == 0.0:
        return out
    scale = (bg if bg > 0 else 1e-4) * 10.0 ** (snr_db / 20.0) / ev
    out[start:start + len(event)] += (scale * np.asarray(event, dtype=np.float64)).astype(np.float32)
    return out


def gain_db(x: np.ndarray, db: float) -> np.ndarray:
    return (np.asarray(x, dtype=np.float32) * np.float32(10.0 ** (db / 20.0))).astype(np.float32)


def time_shift(x: np.ndarray, shift: int) -> np.ndarray:
    """Circular shift by ``shift`` samples (positive: later)."""
    return np.roll(np.asarray(x, dtype=np.float32), shift)


def add_noise(x: np.ndarray, noise: np.ndarray, snr_db: float, rng: np.random.Generator) -> np.ndarray:
    """x plus a random excerpt of ``noise`` (looped when shorter) at snr_db over the whole clip."""
    x = np.asarray(x, dtype=np.float32)
    if len(noise) == 0 or rms(noise) == 0.0 or rms(x) == 0.0:
        return x
    reps = int(np.ceil((len(x) + len(noise)) / len(noise)))
    tiled = np.tile(noise, reps)
    off = int(rng.integers(0, len(noise)))
    piece = tiled[off:off + len(x)].astype(np.float64)
    scale = rms(x) / (rms(piece) + 1e-12) * 10.0 ** (-snr_db / 20.0)
    return (x + scale * piece).astype(np.float32)


def _stft(x: np.ndarray, n_fft: int, hop: int) -> np.ndarray:
    win = np.hanning(n_fft + 1)[:-1]
    pad = np.pad(x, (n_fft // 2, n_fft // 2 + n_fft))
    k = 1 + (len(pad) - n_fft) // hop
    idx = np.arange(n_fft)[None, :] + hop * np.arange(k)[:, None]
    return np.fft.rfft(pad[idx] * win, axis=1)


def time_stretch(x: np.ndarray, rate: float, n_fft: int = 1024, hop: int = 256) -> np.ndarray:
    """Phase-vocoder time stretch: the same pitch, duration divided by ``rate`` (rate > 1 is faster).

    x (n,) → (about n / rate,) float32.
    """
    x = np.asarray(x, dtype=np.float64)
    if rate <= 0:
        raise ValueError("rate must be positive")
    if len(x) < n_fft or abs(rate - 1.0) < 1e-9:
        return x.astype(np.float32)
    spec = _stft(x, n_fft, hop)
    steps = np.arange(0, spec.shape[0] - 1, rate)
    omega = 2 * np.pi * hop * np.arange(spec.shape[1]) / n_fft
    phase = np.angle(spec[0])
    out = np.zeros((len(steps), spec.shape[1]), dtype=complex)
    for i, t in enumerate(steps):
        j = int(t)
        frac = t - j
        mag = (1 - frac) * np.abs(spec[j]) + frac * np.abs(spec[j + 1])
        out[i] = mag * np.exp(1j * phase)
        dphi = np.angle(spec[j + 1]) - np.angle(spec[j]) - omega
        dphi -= 2 * np.pi * np.round(dphi / (2 * np.pi))
        phase = phase + omega + dphi
    win = np.hanning(n_fft + 1)[:-1]
    frames = np.fft.irfft(out, n=n_fft, axis=1) * win
    n_out = hop * (len(steps) - 1) + n_fft
    y = np.zeros(n_out)
    norm = np.zeros(n_out)
    for i, fr in enumerate(frames):
        y[i * hop:i * hop + n_fft] += fr
        norm[i * hop:i * hop + n_fft] += win**2
    y = y / np.maximum(norm, 1e-8)
    target = int(round(len(x) / rate))
    return y[n_fft // 2:n_fft // 2 + target].astype(np.float32)


def pitch_shift(x: np.ndarray, sr: int, semitones: float) -> np.ndarray:
    """Shift pitch by ``semitones`` keeping the duration (time stretch, then resampling). (n,) → (n,)."""
    if abs(semitones) < 1e-9:
        return np.asarray(x, dtype=np.float32)
    factor = 2.0 ** (semitones / 12.0)
    stretched = time_stretch(x, 1.0 / factor)
    # playing the stretched clip faster by `factor` restores the length and raises the pitch
    up = int(round(sr / factor))
    y = resample(stretched, sr, up) if up > 0 else stretched
    n = len(x)
    return np.pad(y, (0, max(0, n - len(y))))[:n].astype(np.float32)


def place_events(background: np.ndarray, sr: int, events: list[np.ndarray], snr_db: float,
                 rng: np.random.Generator, *, gap_s: tuple[float, float] = (1.0, 2.0),
                 lead_s: float = 0.5) -> tuple[np.ndarray, list[tuple[float, float, int]]]:
    """Place events one after another over a background, each at snr_db against the background
    under it, with random gaps; events that no longer fit are left out.

    background (n,), events: list of (m_i,) arrays (already trimmed to their active span).
    Returns (mixture (n,) float32, [(onset_s, offset_s, index into events), ...]).
    """
    mix = np.array(background, dtype=np.float32, copy=True)
    placed = []
    t = lead_s + float(rng.uniform(0.0, gap_s[0]))
    for i, ev in enumerate(events):
        start = int(round(t * sr))
        if start + len(ev) > len(background) - int(lead_s * sr):
            break
        under = background[start:start + len(ev)]
        scale = rms(under) * 10.0 ** (snr_db / 20.0) / max(rms(ev), 1e-12)
        mix[start:start + len(ev)] += (scale * ev).astype(np.float32)
        placed.append((start / sr, (start + len(ev)) / sr, i))
        t = (start + len(ev)) / sr + float(rng.uniform(*gap_s))
    return mix, placed


#: SNRs (dB) at which an example is mixed over a background recording.
BACKGROUND_SNRS_DB = (0.0, 5.0, 10.0, 20.0)


def random_augment(x: np.ndarray, sr: int, rng: np.random.Generator,
                   backgrounds: list[np.ndarray] | None = None, *, eq: bool = False) -> np.ndarray:
    """One random training variant of a clip (n,) → (m,) float32: time stretch (0.85–1.15, half the
    time), pitch shift (±2 semitones, half the time), 0–0.5 s of lead and tail (time shift), then
    either a random excerpt of one of ``backgrounds`` at one of :data:`BACKGROUND_SNRS_DB` ±2.5 dB
    (half the time, when given) or coloured noise (white to brown) at 5–30 dB SNR (80 % of the
    rest); with ``eq``, a random channel response (:func:`random_eq`); and a gain that puts the
    peak between −30 dB and −3 dB of full scale."""
    from workers.acoustic.synth import coloured_noise

    y = np.asarray(x, dtype=np.float32)
    if rng.uniform() < 0.5:
        y = time_stretch(y, float(rng.uniform(0.85, 1.15)))
    if rng.uniform() < 0.5:
        y = pitch_shift(y, sr, float(rng.uniform(-2.0, 2.0)))
    y = np.pad(y, (int(rng.uniform(0, 0.5) * sr), int(rng.uniform(0, 0.5) * sr)))
    if backgrounds and rng.uniform() < 0.5:
        snr = float(BACKGROUND_SNRS_DB[int(rng.integers(len(BACKGROUND_SNRS_DB)))] + rng.uniform(-2.5, 2.5))
        y = add_noise(y, backgrounds[int(rng.integers(len(backgrounds)))], snr, rng)
    elif rng.uniform() < 0.8:
        y = add_noise(y, coloured_noise(rng, len(y), float(rng.uniform(0.0, 2.0))), float(rng.uniform(5, 30)), rng)
    if eq:
        y = random_eq(y, sr, rng)
    peak = float(np.max(np.abs(y))) if len(y) else 0.0
    if peak > 0:
        y = gain_db(y / peak, float(rng.uniform(-30.0, -3.0)))
    return y.astype(np.float32)


def random_eq(x: np.ndarray, sr: int, rng: np.random.Generator) -> np.ndarray:
    """A random microphone / channel response on (n,) → (n,) float32: a 2nd-order high-pass at
    20–400 Hz, a 2nd-order low-pass at 3–10 kHz (each 70 % of the time) and a peaking band of
    ±9 dB at 200 Hz–6 kHz (half the time)."""
    from scipy.signal import butter, sosfilt

    y = np.asarray(x, dtype=np.float64)
    if rng.uniform() < 0.7:
        y = sosfilt(butter(2, float(np.exp(rng.uniform(np.log(20.0), np.log(400.0)))), btype="high", fs=sr,
                           output="sos"), y)
    if rng.uniform() < 0.7:
        y = sosfilt(butter(2, float(rng.uniform(3000.0, min(10000.0, 0.45 * sr))), btype="low", fs=sr,
                           output="sos"), y)
    if rng.uniform() < 0.5:
        f0 = float(np.exp(rng.uniform(np.log(200.0), np.log(6000.0))))
        band = sosfilt(butter(2, [f0 / 1.41, min(f0 * 1.41, 0.45 * sr)], btype="band", fs=sr, output="sos"), y)
        y = y + (10.0 ** (float(rng.uniform(-9.0, 9.0)) / 20.0) - 1.0) * band
    return y.astype(np.float32)


def distance_and_reverb(x: np.ndarray, sr: int, rng: np.random.Generator) -> np.ndarray:
    """Place a dry clip (n,) at a distance in a reverberant street: air absorption as a 2nd-order
    low-pass at 2.5–10 kHz, then convolution with an impulse response made of the direct sound
    plus exponentially decaying noise (RT60 0.2–1.5 s, direct-to-reverberant ratio −3 to +12 dB).
    Returns (n + tail,) float32 with the same peak as x."""
    from scipy.signal import butter, fftconvolve, sosfilt

    y = np.asarray(x, dtype=np.float64)
    cutoff = float(rng.uniform(2500.0, min(10000.0, 0.45 * sr)))
    y = sosfilt(butter(2, cutoff, btype="low", fs=sr, output="sos"), y)
    rt60 = float(rng.uniform(0.2, 1.5))
    t = np.arange(int(rt60 * sr)) / sr
    tail = rng.standard_normal(len(t)) * np.exp(-6.9 * t / rt60)
    tail *= np.sqrt(1.0 / max(np.sum(tail**2), 1e-12)) * 10.0 ** (-float(rng.uniform(-3.0, 12.0)) / 20.0)
    ir = np.concatenate(([1.0], np.zeros(int(rng.uniform(0.005, 0.03) * sr)), tail))
    out = fftconvolve(y, ir)
    peak_in = float(np.max(np.abs(x))) if len(x) else 0.0
    peak_out = float(np.max(np.abs(out))) if len(out) else 0.0
    return (out * (peak_in / peak_out) if peak_out > 0 else out).astype(np.float32)
