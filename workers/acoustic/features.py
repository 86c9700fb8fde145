"""Hand-crafted clip features: MFCC, chromagram, mel spectrogram, spectral contrast, tonnetz, tempogram.

The six feature families the sensor's classifier used, each summarised over time by its mean and
standard deviation into one fixed-length vector (:data:`FEATURE_NAMES` lists every component).
They follow librosa 0.11's definitions (Slaney mel filters, ``power_to_db`` with an 80 dB range,
DCT-II MFCCs, Ellis' chroma filters, octave-band contrast, tonal centroids, autocorrelation
tempogram) and are implemented on numpy/scipy so that extraction needs neither numba nor its
compile time on a small CPU; tests compare them with librosa where it is installed. Two choices
differ from librosa's defaults: chroma uses tuning 0 (no pitch-tracking tuning estimate) and the
tonnetz is computed from the STFT chroma rather than a constant-Q one.

All clips are first resampled to :data:`FEATURE_SR`; an STFT frame is 2048 samples (93 ms) with a
hop of 512 (23 ms).

Two feature sets (:data:`FEATURE_SETS`): ``dissertation``, the 434 values above
(:func:`extract_features`), and ``extended`` (:func:`extract_extended_features`), those 434
followed by 210 values describing how the sound evolves over time (:data:`EXTRA_NAMES`): MFCC
deltas, per-channel energy normalised (PCEN) mel bands, frame-energy statistics, spectral
flatness / centroid / roll-off, and the envelope modulation spectrum of four mel regions.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from scipy.fft import dct
from scipy.signal import lfilter

from workers.acoustic.audio import resample

FEATURE_SR = 22050
N_FFT = 2048
HOP = 512
N_MELS = 128
N_MFCC = 40
N_CHROMA = 12
N_CONTRAST_BANDS = 6
TEMPO_WIN = 384
TEMPO_GROUPS = 24
#: Shortest clip the features are computed on; shorter input is zero-padded symmetrically.
MIN_SAMPLES = N_FFT
FEATURE_VERSION = 1


def _hz_to_mel(f: float | np.ndarray) -> np.ndarray:
    f = np.asarray(f, dtype=np.float64)
    f_sp = 200.0 / 3
    mels = f / f_sp
    min_log_hz = 1000.0
    logstep = np.log(6.4) / 27.0
    return np.where(f >= min_log_hz, min_log_hz / f_sp + np.log(np.maximum(f, 1e-12) / min_log_hz) / logstep, mels)


def _mel_to_hz(m: np.ndarray) -> np.ndarray:
    m = np.asarray(m, dtype=np.float64)
    f_sp = 200.0 / 3
    min_log_mel = 1000.0 / f_sp
    logstep = np.log(6.4) / 27.0
    return np.where(m >= min_log_mel, 1000.0 * np.exp(logstep * (m - min_log_mel)), f_sp * m)


@lru_cache(maxsize=8)
def mel_filters(sr: int = FEATURE_SR, n_fft: int = N_FFT, n_mels: int = N_MELS) -> np.ndarray:
    """Slaney-style triangular mel filters, area-normalised: (n_mels, 1 + n_fft // 2)."""
    fftfreqs = np.fft.rfftfreq(n_fft, 1.0 / sr)
    mel_f = _mel_to_hz(np.linspace(_hz_to_mel(0.0), _hz_to_mel(sr / 2.0), n_mels + 2))
    fdiff = np.diff(mel_f)
    ramps = mel_f[:, None] - fftfreqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    weights *= (2.0 / (mel_f[2:n_mels + 2] - mel_f[:n_mels]))[:, None]
    return weights


@lru_cache(maxsize=8)
def chroma_filters(sr: int = FEATURE_SR, n_fft: int = N_FFT, n_chroma: int = N_CHROMA) -> np.ndarray:
    """Ellis' Gaussian chroma filters (tuning 0, centred on octave 5, 2 octaves wide, starting at C):
    (n_chroma, 1 + n_fft // 2)."""
    frequencies = np.linspace(0, sr, n_fft, endpoint=False)[1:]
    a440 = 440.0
    frqbins = n_chroma * np.log2(frequencies / (a440 / 16.0))
    frqbins = np.concatenate(([frqbins[0] - 1.5 * n_chroma], frqbins))
    binwidth = np.concatenate((np.maximum(frqbins[1:] - frqbins[:-1], 1.0), [1.0]))
    d = np.subtract.outer(frqbins, np.arange(0, n_chroma, dtype=np.float64)).T
    half = np.round(n_chroma / 2.0)
    d = np.remainder(d + half + 10 * n_chroma, n_chroma) - half
    wts = np.exp(-0.5 * (2 * d / np.tile(binwidth, (n_chroma, 1))) ** 2)
    wts /= np.maximum(np.linalg.norm(wts, axis=0, keepdims=True), np.finfo(np.float64).tiny)
    wts *= np.tile(np.exp(-0.5 * (((frqbins / n_chroma - 5.0) / 2.0) ** 2)), (n_chroma, 1))
    wts = np.roll(wts, -3 * (n_chroma // 12), axis=0)
    return np.ascontiguousarray(wts[:, : 1 + n_fft // 2])


def stft_magnitude(y: np.ndarray, n_fft: int = N_FFT, hop: int = HOP) -> np.ndarray:
    """|STFT| with a periodic Hann window, frames centred (zero padding n_fft/2 each side).

    y (n,) → (1 + n_fft // 2, 1 + n // hop) float64.
    """
    y = np.asarray(y, dtype=np.float64)
    pad = np.pad(y, (n_fft // 2, n_fft // 2))
    k = 1 + (len(pad) - n_fft) // hop
    win = np.hanning(n_fft + 1)[:-1]
    frames = np.lib.stride_tricks.sliding_window_view(pad, n_fft)[::hop][:k]
    return np.abs(np.fft.rfft(frames * win, axis=1)).T


def power_to_db(s: np.ndarray, amin: float = 1e-10, top_db: float | None = 80.0) -> np.ndarray:
    """10·log10(max(amin, s)), floored at (max − top_db); reference power 1."""
    out = 10.0 * np.log10(np.maximum(amin, s))
    if top_db is not None:
        out = np.maximum(out, out.max() - top_db)
    return out


def spectral_contrast(mag: np.ndarray, sr: int = FEATURE_SR, n_fft: int = N_FFT, fmin: float = 200.0,
                      n_bands: int = N_CONTRAST_BANDS, quantile: float = 0.02) -> np.ndarray:
    """Octave-band peak-minus-valley contrast in dB: mag (bins, frames) → (n_bands + 1, frames)."""
    freq = np.fft.rfftfreq(n_fft, 1.0 / sr)
    octa = np.zeros(n_bands + 2)
    octa[1:] = fmin * (2.0 ** np.arange(0, n_bands + 1))
    valley = np.zeros((n_bands + 1, mag.shape[1]))
    peak = np.zeros_like(valley)
    for k, (f_low, f_high) in enumerate(zip(octa[:-1], octa[1:], strict=True)):
        band = (freq >= f_low) & (freq <= f_high)
        idx = np.flatnonzero(band)
        if k > 0:
            band[idx[0] - 1] = True
        if k == n_bands:
            band[idx[-1] + 1:] = True
        sub = mag[band]
        if k < n_bands:
            sub = sub[:-1]
        q = int(max(np.rint(quantile * band.sum()), 1))
        srt = np.sort(sub, axis=0)
        valley[k] = srt[:q].mean(axis=0)
        peak[k] = srt[-q:].mean(axis=0)
    return power_to_db(peak) - power_to_db(valley)


def tonnetz_from_chroma(chroma: np.ndarray) -> np.ndarray:
    """Tonal centroids (fifths, minor and major thirds as sin/cos pairs): (12, frames) → (6, frames)."""
    dim_map = np.linspace(0, 12, num=chroma.shape[0], endpoint=False)
    scale = np.asarray([7.0 / 6, 7.0 / 6, 3.0 / 2, 3.0 / 2, 2.0 / 3, 2.0 / 3])
    v = np.multiply.outer(scale, dim_map)
    v[::2] -= 0.5
    r = np.array([1, 1, 1, 1, 0.5, 0.5])
    phi = r[:, None] * np.cos(np.pi * v)
    l1 = np.abs(chroma).sum(axis=0, keepdims=True)
    norm = np.where(l1 < np.finfo(np.float64).tiny, 1.0, l1)
    return phi @ (chroma / norm)


def onset_strength(mel_db: np.ndarray, n_fft: int = N_FFT, hop: int = HOP) -> np.ndarray:
    """Spectral flux of a dB mel spectrogram (bands, frames) → (frames,), aligned like librosa."""
    flux = np.maximum(0.0, mel_db[:, 1:] - mel_db[:, :-1]).mean(axis=0)
    pad = 1 + n_fft // (2 * hop)
    return np.pad(flux, (pad, 0))[: mel_db.shape[1]]


def tempogram(onset_env: np.ndarray, win: int = TEMPO_WIN) -> np.ndarray:
    """Windowed autocorrelation of the onset envelope, max-normalised per frame: (frames,) → (win, frames)."""
    n = len(onset_env)
    padded = np.pad(onset_env, win // 2, mode="linear_ramp", end_values=(0, 0))
    frames = np.lib.stride_tricks.sliding_window_view(padded, win)[:n]
    x = frames * (np.hanning(win + 1)[:-1])
    nfft = 1 << int(np.ceil(np.log2(2 * win - 1)))
    ac = np.fft.irfft(np.abs(np.fft.rfft(x, n=nfft, axis=1)) ** 2, n=nfft, axis=1)[:, :win].T
    peak = np.abs(ac).max(axis=0, keepdims=True)
    return ac / np.where(peak < np.finfo(np.float64).tiny, 1.0, peak)


def feature_frames(y: np.ndarray, sr: int) -> dict[str, np.ndarray]:
    """Every frame-level feature of a clip; each value is (dims, frames).

    y (n,) at sr; resampled to FEATURE_SR and zero-padded to MIN_SAMPLES when shorter.
    """
    return _frames_and_spectra(y, sr)[0]


def _frames_and_spectra(y: np.ndarray, sr: int) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray]:
    """(:func:`feature_frames`, STFT power (bins, frames), mel power (N_MELS, frames))."""
    x = resample(np.asarray(y, dtype=np.float32), sr, FEATURE_SR).astype(np.float64)
    if len(x) < MIN_SAMPLES:
        extra = MIN_SAMPLES - len(x)
        x = np.pad(x, (extra // 2, extra - extra // 2))
    mag = stft_magnitude(x)
    power = mag**2
    mel = mel_filters() @ power
    mel_db = power_to_db(mel)
    mfcc = dct(mel_db, axis=0, type=2, norm="ortho")[:N_MFCC]
    raw = chroma_filters() @ power
    cmax = raw.max(axis=0, keepdims=True)
    chroma = raw / np.where(cmax < np.finfo(np.float64).tiny, 1.0, cmax)
    return {
        "mfcc": mfcc,
        "chroma": chroma,
        "mel": mel_db,
        "contrast": spectral_contrast(mag),
        "tonnetz": tonnetz_from_chroma(chroma),
        "tempogram": tempogram(onset_strength(mel_db)),
    }, power, mel


def _tempo_groups(t: np.ndarray) -> np.ndarray:
    """(TEMPO_WIN, frames) → (TEMPO_GROUPS, frames): mean over equal groups of lags 1..TEMPO_WIN − 1."""
    lags = t[1:]
    size = lags.shape[0] // TEMPO_GROUPS
    return lags[: size * TEMPO_GROUPS].reshape(TEMPO_GROUPS, size, -1).mean(axis=1)


def _names() -> list[str]:
    dims = {"mfcc": N_MFCC, "chroma": N_CHROMA, "mel": N_MELS, "contrast": N_CONTRAST_BANDS + 1,
            "tonnetz": 6, "tempogram": TEMPO_GROUPS}
    return [f"{fam}_{stat}_{i}" for fam, d in dims.items() for stat in ("mean", "std") for i in range(d)]


#: The name of every component of :func:`extract_features`'s vector, in order.
FEATURE_NAMES: tuple[str, ...] = tuple(_names())
N_FEATURES = len(FEATURE_NAMES)


def extract_features(y: np.ndarray, sr: int) -> np.ndarray:
    """The fixed-length feature vector of a clip: per family, the mean then the std over frames.

    y (n,) float at sr → (N_FEATURES,) float32, ordered as FEATURE_NAMES.
    """
    return _summary(feature_frames(y, sr)).astype(np.float32)


def _summary(frames: dict[str, np.ndarray]) -> np.ndarray:
    parts = []
    for fam in ("mfcc", "chroma", "mel", "contrast", "tonnetz", "tempogram"):
        f = _tempo_groups(frames[fam]) if fam == "tempogram" else frames[fam]
        parts += [f.mean(axis=1), f.std(axis=1)]
    return np.concatenate(parts)


# ---------------------------------------------------------------- the extended set

PCEN_GROUPS = 32
MOD_REGIONS = 4
#: Edges (Hz) of the envelope modulation bands; the frame rate (43 Hz) puts Nyquist at 21.5 Hz.
MOD_EDGES_HZ = (0.5, 2.0, 4.0, 8.0, 16.0, 22.0)
ENERGY_STATS = ("p10", "p50", "p90", "std", "frac_within_10db", "frac_within_20db", "delta_std", "delta_max")
SHAPE_STATS = ("flatness_mean", "flatness_std", "centroid_mean", "centroid_std", "rolloff_mean", "rolloff_std")


def pcen(mel: np.ndarray, sr: int = FEATURE_SR, hop: int = HOP, gain: float = 0.98, bias: float = 2.0,
         power: float = 0.5, time_constant_s: float = 0.4, eps: float = 1e-6) -> np.ndarray:
    """Per-channel energy normalisation of a mel power spectrogram (bands, frames) → (bands, frames):
    each band divided by its own first-order IIR smoothed level (time constant 0.4 s, started at the
    first frame's level) to the power ``gain``, then root compression (librosa's ``pcen`` defaults).
    A slowly varying background is divided out; onsets stand out."""
    t = time_constant_s * sr / hop
    b = (np.sqrt(1.0 + 4.0 * t**2) - 1.0) / (2.0 * t**2)
    smooth, _ = lfilter([b], [1.0, b - 1.0], mel, axis=1, zi=(1.0 - b) * mel[:, :1])
    return (mel / (eps + smooth) ** gain + bias) ** power - bias**power


def _extra(frames: dict[str, np.ndarray], power: np.ndarray, mel: np.ndarray) -> np.ndarray:
    mfcc = frames["mfcc"]
    d = np.diff(mfcc, axis=1) if mfcc.shape[1] > 1 else np.zeros((mfcc.shape[0], 1))
    parts = [np.abs(d).mean(axis=1), d.std(axis=1)]
    # PCEN on the mel power scaled to 32-bit integer range (as librosa recommends for float audio)
    p = pcen(mel * 2.0**31).reshape(PCEN_GROUPS, N_MELS // PCEN_GROUPS, -1).mean(axis=1)
    parts += [p.mean(axis=1), p.std(axis=1), p.max(axis=1)]
    e = 10.0 * np.log10(power.sum(axis=0) + 1e-12)
    e = e - e.max()
    de = np.diff(e) if len(e) > 1 else np.zeros(1)
    parts.append(np.array([*np.percentile(e, [10, 50, 90]), e.std(), np.mean(e > -10.0), np.mean(e > -20.0),
                           de.std(), de.max()]))
    freqs = np.fft.rfftfreq(N_FFT, 1.0 / FEATURE_SR)
    total = power.sum(axis=0) + 1e-20
    flat = np.exp(np.mean(np.log(power + 1e-20), axis=0)) / (power.mean(axis=0) + 1e-20)
    centroid = (freqs[:, None] * power).sum(axis=0) / total / (FEATURE_SR / 2.0)
    rolloff = (np.cumsum(power, axis=0) < 0.85 * total).sum(axis=0) / power.shape[0]
    parts.append(np.array([flat.mean(), flat.std(), centroid.mean(), centroid.std(), rolloff.mean(), rolloff.std()]))
    env = np.log(mel.reshape(MOD_REGIONS, N_MELS // MOD_REGIONS, -1).sum(axis=1) + 1e-12)
    env = env - env.mean(axis=1, keepdims=True)
    n = max(256, env.shape[1])
    spec = np.abs(np.fft.rfft(env, n=n, axis=1)) ** 2
    mf = np.fft.rfftfreq(n, HOP / FEATURE_SR)
    bands = np.stack([spec[:, (mf >= lo) & (mf < hi)].sum(axis=1)
                      for lo, hi in zip(MOD_EDGES_HZ[:-1], MOD_EDGES_HZ[1:], strict=True)], axis=1)
    parts.append((bands / (bands.sum(axis=1, keepdims=True) + 1e-20)).ravel())
    return np.concatenate(parts)


def _extra_names() -> list[str]:
    names = [f"mfcc_delta_{s}_{i}" for s in ("absmean", "std") for i in range(N_MFCC)]
    names += [f"pcen_{s}_{i}" for s in ("mean", "std", "max") for i in range(PCEN_GROUPS)]
    names += [f"energy_{s}" for s in ENERGY_STATS] + list(SHAPE_STATS)
    names += [f"modulation_{r}_{i}" for r in range(MOD_REGIONS) for i in range(len(MOD_EDGES_HZ) - 1)]
    return names


#: The components the extended set adds after the dissertation's.
EXTRA_NAMES: tuple[str, ...] = tuple(_extra_names())
EXTENDED_NAMES: tuple[str, ...] = FEATURE_NAMES + EXTRA_NAMES
N_EXTENDED = len(EXTENDED_NAMES)
#: Feature set name → component names; a model records the set it was trained on.
FEATURE_SETS: dict[str, tuple[str, ...]] = {"dissertation": FEATURE_NAMES, "extended": EXTENDED_NAMES}


def extract_extended_features(y: np.ndarray, sr: int) -> np.ndarray:
    """The extended vector: :func:`extract_features`'s 434 values then the 210 of :data:`EXTRA_NAMES`.

    y (n,) float at sr → (N_EXTENDED,) float32, ordered as EXTENDED_NAMES; its first N_FEATURES
    values equal :func:`extract_features`'s.
    """
    frames, power, mel = _frames_and_spectra(y, sr)
    return np.concatenate([_summary(frames), _extra(frames, power, mel)]).astype(np.float32)


def extract_feature_set(y: np.ndarray, sr: int, feature_set: str = "dissertation") -> np.ndarray:
    """The vector of the named feature set (a key of :data:`FEATURE_SETS`)."""
    if feature_set == "extended":
        return extract_extended_features(y, sr)
    if feature_set == "dissertation":
        return extract_features(y, sr)
    raise ValueError(f"unknown feature set {feature_set!r}; use one of {', '.join(FEATURE_SETS)}")
