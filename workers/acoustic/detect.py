"""The acoustic event detector: FFT band-pass and cross-correlation of consecutive windows.

The sensor's detector, made exact and configurable:

1. The clip is resampled to ``analysis_sr`` and cut into Hamming-windowed frames of ``window``
   samples (256 by default, so a 256-point FFT) every ``hop`` samples.
2. Band-pass: only the FFT bins whose centre frequency lies in [f_low_hz, f_high_hz] are kept; their
   power spectrum is P[k, b] (frame k, band bin b).
3. Adaptive noise floor: N[k, b] is the ``noise_percentile``-th percentile of 10·log10 P over the
   frames within ±noise_window_s/2 of frame k, recomputed every ``noise_update_s`` and linearly
   interpolated in between (so the floor follows slow changes of the background but not events
   shorter than about half that window).
4. Whitening and normalisation: the band power is divided by the floor, R[k, b] = P[k, b] / 10^(N[k, b]/10),
   and compressed, W = R^γ (``compression`` γ = 1 by default: power ratios; γ = 0.5 gives magnitude
   ratios; γ = 0 means W = 10·log10 R, dB above the floor). Each frame is then centred over its band
   bins, w_k = W[k] − mean_b W[k].
5. Cross-correlation of consecutive windows, computed with FFTs along the bin axis:
   r_k(ℓ) = Σ_b w_k[b] · w_{k−1}[b + ℓ] / (‖w_k‖ · ‖w_{k−1}‖), and c_k = max over |ℓ| ≤ max_lag_bins.
   c_k is a Pearson correlation in [−1, 1]: near 0 over a stationary background (its whitened
   spectrum is random from frame to frame, apart from the part the overlapping windows share),
   high while a sound keeps the same spectral shape above the floor over consecutive frames (a
   tone, a harmonic stack, a broadband burst). The small lag range follows sweeping tones such as
   sirens. The result does not depend on the clip's gain.
6. c is smoothed by a moving average of ``smooth_s``; frames where it exceeds ``threshold`` start an
   event, which lasts while it stays above ``threshold · release_ratio`` (hysteresis) and the frame's
   band level is at least ``min_excess_db`` above the floor.
7. Runs shorter than ``min_duration_s`` are dropped, the pre/post buffers widen the others (clipped
   to the clip), and segments then closer than ``merge_gap_s`` are merged.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from schemas.errors import InputError
from workers.acoustic.audio import resample


@dataclass(frozen=True)
class DetectParams:
    """Detector settings; every time is in seconds and every frequency in Hz."""

    analysis_sr: int | None = 22050  # resample to this rate first (None: keep the clip's rate)
    window: int = 256  # samples per Hamming-windowed frame = FFT size
    hop: int = 128  # samples between frame starts
    f_low_hz: float = 250.0  # band-pass: lowest kept bin centre
    f_high_hz: float = 8000.0  # band-pass: highest kept bin centre (clipped to Nyquist)
    noise_percentile: float = 20.0
    noise_window_s: float = 30.0
    noise_update_s: float = 1.0
    max_lag_bins: int = 1
    compression: float = 1.0  # γ of W = (P / floor)^γ; 0: dB
    smooth_s: float = 0.3
    threshold: float = 0.5  # on the smoothed correlation c
    release_ratio: float = 0.7
    min_excess_db: float = 0.0
    min_duration_s: float = 0.1
    merge_gap_s: float = 0.3
    pre_buffer_s: float = 0.0
    post_buffer_s: float = 0.0

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Segment:
    """A detected event: onset and offset within the clip (s) and its mean smoothed correlation."""

    onset_s: float
    offset_s: float
    score: float


@dataclass(frozen=True)
class DetectionTrace:
    """The detector's per-frame signals, for plots and tuning.

    times_s (k,): centre time of each consecutive-window pair; corr (k,): smoothed correlation c;
    excess_db (k,): band level above the noise floor; active (k,): the frames inside events.
    """

    times_s: np.ndarray
    corr: np.ndarray
    excess_db: np.ndarray
    active: np.ndarray


def _check(samples: np.ndarray, sr: int, p: DetectParams) -> np.ndarray:
    x = np.asarray(samples, dtype=np.float32)
    if x.ndim != 1:
        raise InputError(f"detect_events wants mono samples of shape (n,), got {x.shape}.", code="bad_audio_shape")
    if sr <= 0:
        raise InputError(f"sample rate must be positive, got {sr}.", code="bad_sample_rate")
    if p.window < 16 or p.hop < 1 or p.hop > p.window:
        raise InputError("window must be ≥ 16 samples and 1 ≤ hop ≤ window.", code="bad_detect_params",
                         details=p.as_dict())
    if not 0.0 <= p.f_low_hz < p.f_high_hz:
        raise InputError("need 0 ≤ f_low_hz < f_high_hz.", code="bad_detect_params", details=p.as_dict())
    if not np.isfinite(x).all():
        raise InputError("samples contain NaN or infinite values.", code="non_finite_audio")
    return x


def band_power(samples: np.ndarray, sr: int, p: DetectParams) -> tuple[np.ndarray, np.ndarray]:
    """Hamming-windowed power spectra of the band-pass bins.

    samples (n,) at sr. Returns (P (frames, bins) float64, bin centre frequencies (bins,)).
    """
    n = p.window
    x = samples if len(samples) >= n else np.pad(samples, (0, n - len(samples)))
    frames = sliding_window_view(x.astype(np.float64), n)[:: p.hop]
    spec = np.fft.rfft(frames * np.hamming(n), axis=1)
    freqs = np.fft.rfftfreq(n, 1.0 / sr)
    keep = (freqs >= p.f_low_hz) & (freqs <= min(p.f_high_hz, sr / 2.0))
    if keep.sum() < 3:
        raise InputError(f"the band [{p.f_low_hz}, {p.f_high_hz}] Hz keeps fewer than 3 FFT bins at {sr} Hz "
                         f"with a {n}-point FFT; widen it.", code="bad_detect_params", details=p.as_dict())
    power = spec[:, keep].real ** 2 + spec[:, keep].imag ** 2
    return power, freqs[keep]


def noise_floor_db(level_db: np.ndarray, frame_rate: float, p: DetectParams) -> np.ndarray:
    """Running per-bin percentile of level_db (frames, bins) → floor (frames, bins), in dB."""
    k = level_db.shape[0]
    half = max(1, int(round(p.noise_window_s * frame_rate / 2)))
    step = max(1, int(round(p.noise_update_s * frame_rate)))
    if k <= 2 * half:
        return np.broadcast_to(np.percentile(level_db, p.noise_percentile, axis=0), level_db.shape)
    centres = np.arange(0, k, step)
    if centres[-1] != k - 1:
        centres = np.append(centres, k - 1)
    stride = max(1, (2 * half) // 2000)  # a percentile over ≤ ~2000 frames estimates it as well
    anchors = np.stack([np.percentile(level_db[max(0, c - half): c + half + 1: stride], p.noise_percentile, axis=0)
                        for c in centres])
    frames = np.arange(k)
    return np.stack([np.interp(frames, centres, anchors[:, b]) for b in range(level_db.shape[1])], axis=1)


def consecutive_correlation(whitened: np.ndarray, max_lag: int) -> np.ndarray:
    """Normalised cross-correlation of consecutive frames along the bin axis, best lag within ±max_lag.

    whitened (frames, bins). Returns c (frames − 1,): c[k−1] relates frames k−1 and k. Frames are
    centred over their bins first; a frame with zero variance correlates 0 with anything.
    """
    w = whitened - whitened.mean(axis=1, keepdims=True)
    norms = np.linalg.norm(w, axis=1)
    m = w.shape[1]
    nfft = 1 << int(np.ceil(np.log2(2 * m)))
    spec = np.fft.rfft(w, n=nfft, axis=1)
    xc = np.fft.irfft(spec[1:] * np.conj(spec[:-1]), n=nfft, axis=1)  # xc[k, l] = Σ_b w_{k+1}[b+l] w_k[b]
    lags = np.r_[0 : max_lag + 1, nfft - max_lag : nfft] if max_lag > 0 else np.array([0])
    best = xc[:, lags].max(axis=1)
    denom = norms[1:] * norms[:-1]
    out = np.zeros_like(best)
    ok = denom > 1e-12 * max(float(denom.max(initial=0.0)), 1e-300)
    out[ok] = best[ok] / denom[ok]
    return np.clip(out, -1.0, 1.0)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [start, end) of the True runs of a boolean (k,) array."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True))


def detection_trace(samples: np.ndarray, sr: int, params: DetectParams = DetectParams()) -> DetectionTrace:
    """The per-frame signals behind :func:`detect_events` (see the module docstring for each step)."""
    p = params
    x = _check(samples, sr, p)
    if p.analysis_sr is not None and p.analysis_sr != sr:
        x, sr = resample(x, sr, p.analysis_sr), p.analysis_sr
    power, _ = band_power(x, sr, p)
    frame_rate = sr / p.hop
    ref = float(power.mean())
    eps = 1e-10 * ref if ref > 0 else 1e-30
    level = 10.0 * np.log10(power + eps)
    floor = noise_floor_db(level, frame_rate, p)
    white = (10.0 ** ((level - floor) / 10.0)) ** p.compression if p.compression > 0 else level - floor
    corr = consecutive_correlation(white, p.max_lag_bins)
    band_db = 10.0 * np.log10(power.sum(axis=1) + eps) - 10.0 * np.log10((10.0 ** (floor / 10.0)).sum(axis=1) + eps)
    excess = 0.5 * (band_db[1:] + band_db[:-1])
    width = max(1, int(round(p.smooth_s * frame_rate)))
    if width > 1 and len(corr) > 0:
        kernel = np.ones(width) / width
        corr = np.convolve(np.pad(corr, (width // 2, width - 1 - width // 2), mode="edge"), kernel, mode="valid")
        excess = np.convolve(np.pad(excess, (width // 2, width - 1 - width // 2), mode="edge"), kernel, mode="valid")
    loud = excess >= p.min_excess_db
    on = (corr > p.threshold) & loud
    hold = (corr > p.threshold * p.release_ratio) & loud
    active = np.zeros_like(on)
    for s, e in _runs(hold):
        if on[s:e].any():
            active[s:e] = True
    times = (np.arange(len(corr)) * p.hop + (p.window + p.hop) / 2.0) / sr
    return DetectionTrace(times_s=times, corr=corr, excess_db=excess, active=active)


def detect_events(samples: np.ndarray, sr: int, params: DetectParams = DetectParams()) -> list[Segment]:
    """Detect sound events in a mono clip.

    samples (n,) float, sr in Hz. Returns segments sorted by onset, non-overlapping, within
    [0, n / sr]. Raises InputError for non-mono or non-finite input and for unusable params.
    """
    p = params
    duration = len(samples) / sr if sr > 0 else 0.0
    trace = detection_trace(samples, sr, p)
    asr = p.analysis_sr or sr
    half = (p.window + p.hop) / 2.0 / asr  # a pair of consecutive windows spans centre ± half
    spans = []
    for s, e in _runs(trace.active):
        on, off = trace.times_s[s] - half, trace.times_s[e - 1] + half
        if off - on >= p.min_duration_s:
            spans.append([max(0.0, on - p.pre_buffer_s), min(duration, off + p.post_buffer_s),
                          float(trace.corr[s:e].mean())])
    merged: list[list[float]] = []
    for seg in spans:
        if merged and seg[0] - merged[-1][1] <= p.merge_gap_s:
            a = merged[-1]
            la, lb = a[1] - a[0], seg[1] - seg[0]
            merged[-1] = [a[0], max(a[1], seg[1]), (a[2] * la + seg[2] * lb) / max(la + lb, 1e-12)]
        else:
            merged.append(seg)
    return [Segment(onset_s=round(on, 4), offset_s=round(off, 4), score=round(score, 4)) for on, off, score in merged]
