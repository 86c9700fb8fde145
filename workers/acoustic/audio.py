"""Audio input: ``load_audio`` (WAV / FLAC / OGG through libsndfile) and resampling.

Everything downstream works on mono float32 arrays of shape (n,) with values in about [-1, 1].
"""

from __future__ import annotations

import io
from math import gcd
from pathlib import Path
from typing import BinaryIO

import numpy as np
import soundfile as sf
from scipy.signal import resample_poly

from schemas.errors import InputError, TooLargeError

#: Containers accepted by :func:`load_audio` (libsndfile's names, as ``soundfile.info`` reports them).
ACCEPTED_FORMATS = ("WAV", "WAVEX", "FLAC", "OGG", "RF64", "W64")
#: The longest clip :func:`load_audio` accepts by default, seconds.
MAX_DURATION_S = 600.0


def load_audio(
    source: str | Path | BinaryIO | bytes,
    *,
    max_duration_s: float = MAX_DURATION_S,
    name: str | None = None,
) -> tuple[np.ndarray, int]:
    """Read an audio file and mix it down to mono.

    source: a path, an open binary file or the file's bytes.
    Returns (samples (n,) float32, sample rate in Hz); multichannel input is averaged.
    Raises InputError ``unreadable_audio`` (not a WAV/FLAC/OGG file libsndfile can decode),
    ``unsupported_audio_format``, ``empty_audio`` (no samples, or only zeros), ``non_finite_audio``
    (NaN or infinite float samples) and TooLargeError ``audio_too_long`` (longer than max_duration_s,
    checked from the header before the samples are decoded).
    """
    label = name or (str(source) if isinstance(source, str | Path) else "the uploaded audio")
    if isinstance(source, bytes | bytearray):
        source = io.BytesIO(bytes(source))
    if isinstance(source, str | Path) and not Path(source).is_file():
        raise InputError(f"'{label}' is not a readable file.", code="file_not_found",
                         details={"path": str(source)})
    try:
        info = sf.info(source)
        if hasattr(source, "seek"):
            source.seek(0)
    except (sf.LibsndfileError, RuntimeError, TypeError) as exc:
        raise InputError(f"'{label}' is not an audio file this service can decode ({exc}). "
                         "Send WAV, FLAC or OGG Vorbis.", code="unreadable_audio") from exc
    if info.format not in ACCEPTED_FORMATS:
        raise InputError(f"'{label}' is {info.format_info}; send WAV, FLAC or OGG Vorbis.",
                         code="unsupported_audio_format", details={"format": info.format})
    if info.frames <= 0 or info.samplerate <= 0:
        raise InputError(f"'{label}' holds no audio samples.", code="empty_audio")
    duration = info.frames / info.samplerate
    if duration > max_duration_s:
        raise TooLargeError(
            f"'{label}' lasts {duration:.1f} s, more than the {max_duration_s:.0f} s allowed; "
            "split it into shorter clips.",
            code="audio_too_long", details={"duration_s": duration, "max_duration_s": max_duration_s})
    try:
        data, sr = sf.read(source, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError) as exc:
        raise InputError(f"'{label}' could not be decoded ({exc}); the file may be truncated.",
                         code="unreadable_audio") from exc
    if data.shape[0] == 0:
        raise InputError(f"'{label}' holds no audio samples.", code="empty_audio")
    if not np.isfinite(data).all():
        raise InputError(f"'{label}' contains NaN or infinite samples.", code="non_finite_audio")
    mono = data.mean(axis=1, dtype=np.float64).astype(np.float32)
    if not np.any(mono):
        raise InputError(f"'{label}' is digital silence (every sample is zero).", code="empty_audio")
    return mono, int(sr)


def resample(samples: np.ndarray, sr: int, target_sr: int) -> np.ndarray:
    """Polyphase resampling (Kaiser-windowed FIR) of (n,) samples from sr to target_sr; float32 (m,)."""
    x = np.asarray(samples, dtype=np.float32)
    if sr == target_sr:
        return x
    g = gcd(int(sr), int(target_sr))
    return resample_poly(x, target_sr // g, sr // g).astype(np.float32)
