"""Acoustic event detection and classification on real clips of ../shared/data/audio."""

from __future__ import annotations

import csv
import importlib.util
import io
import json
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from schemas.errors import InputError, TooLargeError
from tests.conftest import shared_path
from workers.acoustic.analyze import analyze_clip
from workers.acoustic.audio import load_audio, resample
from workers.acoustic.augment import active_span, mix_at_snr, pitch_shift, place_events, rms, time_stretch
from workers.acoustic.detect import DetectParams, detect_events
from workers.acoustic.features import (
    EXTENDED_NAMES,
    FEATURE_NAMES,
    N_EXTENDED,
    N_FEATURES,
    extract_extended_features,
    extract_features,
    feature_frames,
    pcen,
)
from workers.acoustic.metrics import (
    event_scores,
    read_annotation_jams,
    read_annotation_txt,
    relabel,
    total_scores,
)
from workers.acoustic.models import DEFAULT_MODEL, Classifier, export_onnx, make_estimator

AUDIO = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "audio"
SR = 22050
SOUNDSCAPES = "scaper_fixtures/soundscapes"
STREET = "scaper_fixtures/background/street/150993__saphe__street-scene-1.wav"
PARK = f"{SOUNDSCAPES}/bgonly_soundscape_20200501_22050.wav"
EVENT_CLIPS = [
    "scaper_fixtures/foreground/car_horn/17-CAR-Rolls-Royce-Horn.wav",
    "scaper_fixtures/foreground/human_voice/42-Human-Vocal-Voice-all-aboard_edit.wav",
    "scaper_fixtures/foreground/human_voice/42-Human-Vocal-Voice-taxi-1_edit.wav",
    "urbansound8k_sample/100032-3-0-0.wav",
    "urbansound8k_sample/102305-6-0-0.wav",
    "urbansound8k_sample/102853-8-0-0.wav",
    "urbansound8k_sample/100648-1-0-0.wav",
    "mikesmales_eval/dog_bark_1.wav",
    "mikesmales_eval/gun_shot_1.wav",
    "mikesmales_eval/siren_1.wav",
    "mikesmales_eval/drilling_1.wav",
    "librosa_data/456440__inspectorj__bird-whistling-robin-single-13.ogg",
]
#: Measured on these mixtures (64 events per SNR; event-based F1, 200 ms onset collar) with the
#: default parameters: +10 dB 0.806 (P 0.83, R 0.78), 0 dB 0.703 (P 0.83, R 0.61), −5 dB 0.451
#: (P 0.61, R 0.36); the asserted floors keep a margin below.
N_MIXTURE_SEEDS = 6
MIXTURE_F1_FLOOR = {10: 0.74, 0: 0.64, -5: 0.39}


def shared(rel: str) -> Path:
    """A file of ../shared/data/audio; skips when absent, except under CI=true where it fails."""
    return shared_path(f"data/audio/{rel}")


_CACHE: dict = {}


def clip(rel: str, sr: int = SR) -> np.ndarray:
    """A real clip, mono, resampled to sr (cached for the session)."""
    key = (rel, sr)
    if key not in _CACHE:
        y, native = load_audio(shared(rel))
        _CACHE[key] = resample(y, native, sr)
    return _CACHE[key]


def segments_as_events(segs) -> list[tuple[float, float, str]]:
    return [(s.onset_s, s.offset_s, "event") for s in segs]


# ---------------------------------------------------------------- loading


def test_load_audio_reads_pcm24_stereo_and_ogg():
    y, sr = load_audio(shared("urbansound8k_sample/103074-7-0-0.wav"))
    assert sr == 48000 and y.dtype == np.float32 and y.ndim == 1
    assert len(y) == sf.info(str(shared("urbansound8k_sample/103074-7-0-0.wav"))).frames
    raw, _ = sf.read(str(shared("urbansound8k_sample/103074-7-0-0.wav")), dtype="float32", always_2d=True)
    np.testing.assert_allclose(y, raw.mean(axis=1), atol=1e-7)
    y2, sr2 = load_audio(shared("librosa_data/456440__inspectorj__bird-whistling-robin-single-13.ogg"))
    assert sr2 == 22050 and abs(len(y2) / sr2 - 2.699) < 0.01
    y3, _ = load_audio(shared("mikesmales_eval/siren_1.wav").read_bytes())  # bytes in, same samples out
    y4, _ = load_audio(shared("mikesmales_eval/siren_1.wav"))
    np.testing.assert_array_equal(y3, y4)


def test_load_audio_reads_flac_losslessly(tmp_path):
    y, sr = load_audio(shared("urbansound8k_sample/102857-5-0-0.wav"))  # PCM_16 stereo
    sf.write(tmp_path / "clip.flac", y, sr, subtype="PCM_16")
    back, sr2 = load_audio(tmp_path / "clip.flac")
    assert sr2 == sr
    np.testing.assert_allclose(back, y, atol=1.0 / 32768)


def _wav_bytes(samples: np.ndarray, sr: int, subtype: str = "PCM_16") -> bytes:
    buf = io.BytesIO()
    sf.write(buf, samples, sr, format="WAV", subtype=subtype)
    return buf.getvalue()


@pytest.mark.parametrize("data, code", [
    (b"this is not audio at all" * 10, "unreadable_audio"),
    (_wav_bytes(np.zeros(0, dtype=np.float32), 16000), "empty_audio"),
    (_wav_bytes(np.zeros(1600, dtype=np.float32), 16000), "empty_audio"),
    (_wav_bytes(np.array([0.1, np.nan, 0.2] * 100, dtype=np.float32), 16000, "FLOAT"), "non_finite_audio"),
])
def test_load_audio_rejects_bad_input(data, code):
    with pytest.raises(InputError) as err:
        load_audio(data)
    assert err.value.code == code and err.value.status == 400 and err.value.message


def test_load_audio_rejects_too_long_before_decoding(tmp_path):
    path = shared("urbansound8k_sample/102853-8-0-0.wav")  # 4.0 s
    with pytest.raises(TooLargeError) as err:
        load_audio(path, max_duration_s=3.0)
    assert err.value.code == "audio_too_long" and err.value.status == 413
    assert abs(err.value.details["duration_s"] - 4.0) < 0.01
    with pytest.raises(InputError) as missing:
        load_audio(tmp_path / "nope.wav")
    assert missing.value.code == "file_not_found"


# ---------------------------------------------------------------- event metric


def test_event_scores_match_sed_eval():
    sed_eval = pytest.importorskip("sed_eval")
    dcase_util = pytest.importorskip("dcase_util")
    rng = np.random.default_rng(3)
    labels = ["a", "b", "c"]
    pairs = []
    for _ in range(12):
        ref, est = [], []
        t = 0.0
        for _ in range(int(rng.integers(0, 6))):
            on = t + rng.uniform(0.1, 2.0)
            off = on + rng.uniform(0.1, 3.0)
            lab = str(rng.choice(labels))
            ref.append((on, off, lab))
            if rng.uniform() < 0.8:  # a noisy estimate: near or far, sometimes relabelled
                jitter = rng.normal(0, 0.2, size=2)
                e_on = on + jitter[0]
                e_off = max(e_on + 0.05, off + jitter[1] * (off - on))
                est.append((e_on, e_off, lab if rng.uniform() < 0.85 else str(rng.choice(labels))))
            t = off
        for _ in range(int(rng.integers(0, 3))):
            on = rng.uniform(0, t + 1)
            est.append((on, on + rng.uniform(0.1, 1), str(rng.choice(labels))))
        pairs.append((ref, est))
    metric = sed_eval.sound_event.EventBasedMetrics(event_label_list=labels, t_collar=0.2, percentage_of_length=0.5)

    def container(events, name):
        return dcase_util.containers.MetaDataContainer(
            [{"filename": name, "event_onset": a, "event_offset": b, "event_label": c} for a, b, c in events])

    for i, (ref, est) in enumerate(pairs):
        metric.evaluate(container(ref, f"f{i}"), container(est, f"f{i}"))
    ours = total_scores(pairs)
    theirs = metric.results_overall_metrics()["f_measure"]
    assert ours.n_ref == sum(len(r) for r, _ in pairs) and ours.tp > 0
    assert ours.f1 == pytest.approx(theirs["f_measure"], abs=1e-9)
    assert ours.precision == pytest.approx(theirs["precision"], abs=1e-9)
    assert ours.recall == pytest.approx(theirs["recall"], abs=1e-9)


def test_event_scores_use_optimal_matching_and_length_collar():
    # est 0 fits both refs, est 1 only the first: a greedy pairing finds 1 match, the optimal one 2
    ref = [(1.0, 2.0, "x"), (1.1, 2.1, "x")]
    est = [(1.05, 2.05, "x"), (0.9, 1.9, "x")]
    assert event_scores(ref, est).tp == 2
    # a 4 s event tolerates an offset 1.9 s off (50 % of its length), not 2.1 s
    assert event_scores([(0.0, 4.0, "x")], [(0.1, 5.9, "x")]).tp == 1
    assert event_scores([(0.0, 4.0, "x")], [(0.1, 6.1, "x")]).tp == 0
    assert event_scores([(0.0, 4.0, "x")], [(0.25, 4.0, "x")]).tp == 0  # onset collar 200 ms
    assert event_scores([(0.0, 4.0, "x")], [(0.1, 4.0, "y")]).tp == 0  # labels must agree


def test_annotation_readers_agree():
    txt = read_annotation_txt(shared(f"{SOUNDSCAPES}/soundscape_20200501_22050.txt"))
    jams = read_annotation_jams(shared(f"{SOUNDSCAPES}/soundscape_20200501_22050.jams"))
    assert [e[2] for e in txt] == ["siren", "car_horn", "human_voice"]
    assert len(jams) == 3
    for a, b in zip(txt, jams, strict=True):
        assert a[2] == b[2] and a[0] == pytest.approx(b[0]) and a[1] == pytest.approx(b[1], abs=1e-6)
    assert read_annotation_jams(shared(f"{SOUNDSCAPES}/bgonly_soundscape_20200501_22050.jams")) == []


# ---------------------------------------------------------------- detection


def test_background_only_soundscape_gives_no_events():
    assert detect_events(clip(PARK), SR) == []


def test_soundscapes_event_f1():
    pairs = []
    for name in ("soundscape", "reverb_soundscape"):
        y = clip(f"{SOUNDSCAPES}/{name}_20200501_22050.wav")
        ref = relabel(read_annotation_jams(shared(f"{SOUNDSCAPES}/{name}_20200501_22050.jams")))
        segs = detect_events(y, SR)
        pairs.append((ref, segments_as_events(segs)))
        # the siren starts at 2.0 s: the first detection starts within the onset collar
        assert abs(segs[0].onset_s - 2.0) <= 0.2
    scores = total_scores(pairs)
    # Class-agnostic: the siren [2, 7] and the voice [7, 7.97] touch, so they come out as one segment
    # matching the siren; the horn lies inside the siren. Measured: P = 1.0, R = 0.333, F1 = 0.5.
    assert scores.precision == 1.0
    assert scores.f1 >= 0.5


def _mixtures(snr_db: float) -> list[tuple[np.ndarray, list]]:
    events = []
    for rel in EVENT_CLIPS:
        y = clip(rel)
        a, b = active_span(y, SR)
        events.append(y[a:b])
    backgrounds = [clip(STREET)[: 28 * SR], clip(PARK)]  # the street recording has a car passing after 29 s
    out = []
    for seed in range(N_MIXTURE_SEEDS):
        rng = np.random.default_rng(seed)
        order = rng.permutation(len(events))
        for bg in backgrounds:
            evs = [events[i] for i in order]
            rng.shuffle(evs)
            mix, placed = place_events(bg, SR, evs, snr_db, rng)
            out.append((mix, [(on, off, "event") for on, off, _ in placed]))
    return out


@pytest.mark.parametrize("snr_db", [10, 0, -5])
def test_mixtures_event_f1_per_snr(snr_db):
    mixtures = _mixtures(snr_db)
    assert sum(len(r) for _, r in mixtures) == 64
    scores = total_scores([(ref, segments_as_events(detect_events(mix, SR))) for mix, ref in mixtures])
    assert scores.f1 >= MIXTURE_F1_FLOOR[snr_db], scores.as_dict()


def test_detection_is_gain_invariant_and_quiet_on_noise():
    y = clip(f"{SOUNDSCAPES}/soundscape_20200501_22050.wav")
    assert detect_events(y, SR) == detect_events(y * np.float32(20.0), SR)
    rng = np.random.default_rng(0)
    assert detect_events(rng.standard_normal(10 * SR).astype(np.float32) * 0.1, SR) == []
    assert detect_events(np.zeros(5 * SR, dtype=np.float32), SR) == []


def test_detector_finds_a_tone_burst_at_its_place():
    rng = np.random.default_rng(1)
    n = 8 * SR
    x = (rng.standard_normal(n) * 0.05).astype(np.float32)
    t = np.arange(int(1.5 * SR)) / SR
    x[3 * SR: 3 * SR + len(t)] += (0.05 * np.sin(2 * np.pi * 1000 * t)).astype(np.float32)  # 0 dB overall
    segs = detect_events(x, SR)
    assert len(segs) == 1
    assert abs(segs[0].onset_s - 3.0) < 0.1 and abs(segs[0].offset_s - 4.5) < 0.1
    buffered = detect_events(x, SR, DetectParams(pre_buffer_s=0.25, post_buffer_s=0.5))
    assert buffered[0].onset_s == pytest.approx(segs[0].onset_s - 0.25, abs=1e-3)
    assert buffered[0].offset_s == pytest.approx(segs[0].offset_s + 0.5, abs=1e-3)
    # out of band: a band-pass that excludes 1 kHz sees nothing
    assert detect_events(x, SR, DetectParams(f_low_hz=2000.0, f_high_hz=8000.0)) == []


def test_detect_handles_clips_shorter_than_a_window():
    rng = np.random.default_rng(2)
    assert detect_events(rng.standard_normal(100).astype(np.float32), SR) == []
    assert analyze_clip(rng.standard_normal(3000).astype(np.float32), SR, Classifier.load(DEFAULT_MODEL)) == []


def test_detect_rejects_bad_input():
    with pytest.raises(InputError):
        detect_events(np.zeros((10, 2)), SR)
    with pytest.raises(InputError):
        detect_events(np.zeros(SR), SR, DetectParams(f_low_hz=5000.0, f_high_hz=100.0))
    with pytest.raises(InputError):
        detect_events(np.full(SR, np.nan), SR)


# ---------------------------------------------------------------- augmentation


def test_mixing_and_stretching_are_exact():
    bg = clip(STREET)[: 5 * SR]
    ev = clip("mikesmales_eval/siren_1.wav")[: SR]
    mix = mix_at_snr(bg, ev, SR, -5.0)
    added = mix[SR: 2 * SR] - bg[SR: 2 * SR]
    assert 20 * np.log10(rms(added) / rms(bg[SR: 2 * SR])) == pytest.approx(-5.0, abs=1e-3)
    assert np.array_equal(mix[:SR], bg[:SR])
    y = time_stretch(ev, 1.25)
    assert len(y) == round(len(ev) / 1.25)
    tone = np.sin(2 * np.pi * 440 * np.arange(SR) / SR).astype(np.float32)
    shifted = pitch_shift(tone, SR, 12.0)
    assert len(shifted) == len(tone)
    freqs = np.fft.rfftfreq(len(tone), 1 / SR)
    assert abs(freqs[np.argmax(np.abs(np.fft.rfft(shifted)))] - 880) < 10


# ---------------------------------------------------------------- features


def test_features_match_librosa():
    librosa = pytest.importorskip("librosa")
    y = clip("mikesmales_eval/siren_1.wav").astype(np.float64)
    ours = feature_frames(y, SR)
    mag = np.abs(librosa.stft(y, n_fft=2048, hop_length=512))
    mel_db = librosa.power_to_db(librosa.feature.melspectrogram(S=mag**2, sr=SR))
    chroma = librosa.feature.chroma_stft(S=mag**2, sr=SR, tuning=0.0)
    ref = {
        "mel": mel_db,
        "mfcc": librosa.feature.mfcc(S=mel_db, n_mfcc=40),
        "chroma": chroma,
        "contrast": librosa.feature.spectral_contrast(S=mag, sr=SR),
        "tonnetz": librosa.feature.tonnetz(chroma=chroma, sr=SR),
        "tempogram": librosa.feature.tempogram(onset_envelope=librosa.onset.onset_strength(y=y, sr=SR), sr=SR),
    }
    for name, expected in ref.items():
        assert ours[name].shape == expected.shape, name
        np.testing.assert_allclose(ours[name], expected, atol=1e-5 * max(1.0, np.abs(expected).max()), err_msg=name)


def test_feature_vector_layout():
    assert len(FEATURE_NAMES) == N_FEATURES == 434 and len(set(FEATURE_NAMES)) == N_FEATURES
    y = clip("scaper_fixtures/lufs/dogbark.wav")  # 0.16 s, shorter than one STFT frame at 44.1 kHz
    v = extract_features(y, SR)
    assert v.shape == (N_FEATURES,) and v.dtype == np.float32 and np.isfinite(v).all()
    y44, sr44 = load_audio(shared("mikesmales_eval/siren_1.wav"))
    a, b = extract_features(y44, sr44), extract_features(clip("mikesmales_eval/siren_1.wav"), SR)
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3)  # the clip's own rate or 22.05 kHz: same vector
    siren, horn = extract_features(clip("mikesmales_eval/siren_1.wav"), SR), v
    assert np.linalg.norm(siren - horn) > 10.0


def test_extended_features_extend_the_dissertation_vector():
    assert N_EXTENDED == len(EXTENDED_NAMES) == 644 == len(set(EXTENDED_NAMES))
    assert EXTENDED_NAMES[:N_FEATURES] == FEATURE_NAMES
    for rel in ("scaper_fixtures/lufs/dogbark.wav", "mikesmales_eval/siren_1.wav", "freesound_ibm_max/gunshots.wav"):
        y = clip(rel)
        v = extract_extended_features(y, SR)
        assert v.shape == (N_EXTENDED,) and v.dtype == np.float32 and np.isfinite(v).all()
        np.testing.assert_array_equal(v[:N_FEATURES], extract_features(y, SR))
        mod = v[EXTENDED_NAMES.index("modulation_0_0"):EXTENDED_NAMES.index("modulation_3_4") + 1].reshape(4, 5)
        np.testing.assert_allclose(mod.sum(axis=1), 1.0, atol=1e-5)  # modulation energies are fractions
        frac10, frac20 = (v[EXTENDED_NAMES.index(f"energy_frac_within_{d}db")] for d in (10, 20))
        assert 0.0 < frac10 <= frac20 <= 1.0
    # impulsive (gun shots) against steady (a siren): a larger share of frames far below the peak
    shots, siren = (extract_extended_features(clip(r), SR) for r in ("freesound_ibm_max/gunshots.wav",
                                                                      "mikesmales_eval/siren_1.wav"))
    i = EXTENDED_NAMES.index("energy_frac_within_10db")
    assert shots[i] < siren[i]


def test_pcen_divides_out_a_steady_level():
    rng = np.random.default_rng(0)
    mel = rng.uniform(0.5, 1.5, size=(8, 400))
    a, b = pcen(mel * 1e6), pcen(mel * 1e9)  # 30 dB apart: PCEN with gain 0.98 is nearly level-free
    assert np.abs(a - b).max() < 0.15 * np.abs(a).max()
    if importlib.util.find_spec("librosa") is None:
        pytest.skip("librosa is not installed")
    import librosa

    # librosa's defaults, except that the smoother starts at the first frame's level (librosa: at 1)
    t = 0.4 * SR / 512
    coef = (np.sqrt(1 + 4 * t**2) - 1) / (2 * t**2)
    ref = librosa.pcen(mel * 1e6, sr=SR, hop_length=512, zi=(1 - coef) * mel[:, :1] * 1e6)
    np.testing.assert_allclose(a, ref, rtol=1e-5, atol=1e-6)


# ---------------------------------------------------------------- models, training


def _write_slices(root: Path, layout: str) -> list[tuple[str, str, int]]:
    """Cut four redistributable recordings into 2 s slices spread over three folds."""
    sources = {"rain": "freesound_ibm_max/rain.wav", "applause": "freesound_ibm_max/applause.wav",
               "train": "freesound_ibm_max/train.wav", "birds": "freesound_ibm_max/birds1.wav"}
    rows = []
    for label, rel in sources.items():
        y = clip(rel)
        for i in range(6):
            fold = i % 3 + 1
            name = f"{label}-{i}.wav"
            folder = root / ("audio" if layout == "esc50" else f"audio/fold{fold}")
            folder.mkdir(parents=True, exist_ok=True)
            sf.write(folder / name, y[i * 2 * SR:(i + 1) * 2 * SR], SR)
            rows.append((name, label, fold))
    return rows


def test_train_urbansound8k_layout(tmp_path):
    from workers.acoustic.train import train

    root = tmp_path / "us8k"
    rows = _write_slices(root, "urbansound8k")
    (root / "metadata").mkdir()
    with open(root / "metadata" / "UrbanSound8K.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["slice_file_name", "fsID", "start", "end", "salience", "fold", "classID", "class"])
        for name, label, fold in rows + [("gone.wav", "rain", 1)]:
            w.writerow([name, 0, 0, 2, 1, fold, 0, label])
    report = train(root, tmp_path / "out", layout="urbansound8k", seed=0)
    assert report["n_clips"] == 24 and report["n_missing"] == 1 and report["folds"] == [1, 2, 3]
    assert report["labels"] == ["applause", "birds", "rain", "train"]
    assert list(report["models"]) == ["mlp", "logreg"]
    comp = report["comparison"]  # the paired comparison with the baseline on the same folds
    assert comp["baseline"] == "mlp" and list(comp["kinds"]) == ["logreg"]
    saved = json.loads((tmp_path / "out" / "report.json").read_text())
    assert saved["comparison"] == comp and len(saved["targets"]) == len(saved["fold_of"]) == 24
    r, y = comp["kinds"]["logreg"], np.array(report["targets"])
    base, other = (np.array(report["models"][k]["held_out_predictions"]) for k in ("mlp", "logreg"))
    assert (r["b"], r["c"]) == (int(np.sum((base == y) & (other != y))), int(np.sum((base != y) & (other == y))))
    assert set(r["fold_difference"]) == {"1", "2", "3"} and 0.0 <= r["mcnemar_p"] <= 1.0
    for kind, n_features in (("mlp", N_FEATURES), ("logreg", N_EXTENDED)):
        m = report["models"][kind]
        assert set(m["fold_accuracy"]) == {"1", "2", "3"}
        # measured: both models classify every held-out slice of these four recordings correctly
        assert m["mean_accuracy"] >= 0.9, m
        cm = np.array(m["confusion"]["row_normalised"])
        np.testing.assert_allclose(cm.sum(axis=1), 1.0)
        counts = np.array(m["confusion"]["counts"])
        assert counts.sum() == 24 and m["pooled_accuracy"] == pytest.approx(np.trace(counts) / 24, abs=1e-4)
        for i, lab in enumerate(report["labels"]):  # per-class P/R/F1 are those of the confusion counts
            c = m["per_class"][lab]
            p, r = counts[i, i] / max(counts[:, i].sum(), 1), counts[i, i] / counts[i].sum()
            assert c["support"] == counts[i].sum() == 6
            assert (c["precision"], c["recall"]) == (pytest.approx(p, abs=1e-4), pytest.approx(r, abs=1e-4))
            assert c["f1"] == pytest.approx(2 * p * r / (p + r) if p + r else 0.0, abs=1e-4)
        saved = json.loads((tmp_path / "out" / f"confusion_{kind}.json").read_text())
        assert saved["labels"] == report["labels"] and saved["counts"] == m["confusion"]["counts"]
        clf = Classifier.load(tmp_path / "out" / f"{kind}.onnx")
        assert clf.labels == tuple(report["labels"]) and clf.n_features == n_features
        assert m["feature_set"] == clf.feature_set == ("dissertation" if kind == "mlp" else "extended")
        label, conf = clf.predict(clf.features(clip("freesound_ibm_max/rain.wav")[:2 * SR], SR))
        assert label == "rain" and 0.5 < conf <= 1.0
        png = tmp_path / "out" / f"confusion_{kind}.png"
        if importlib.util.find_spec("matplotlib") is not None:
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        else:
            assert not png.exists()


def test_train_esc50_layout_from_the_command_line(tmp_path, capsys):
    from workers.acoustic.cli import main

    root = tmp_path / "esc"
    rows = _write_slices(root, "esc50")
    (root / "meta").mkdir()
    with open(root / "meta" / "esc50.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["filename", "fold", "target", "category", "esc10", "src_file", "take"])
        for name, label, fold in rows:
            w.writerow([name, fold, 0, label, False, 0, "A"])
    out = tmp_path / "out"
    assert main(["acoustic", "train", str(root), "--layout", "esc50", "--models", "mlp,logreg", "--out", str(out),
                 "--seed", "1", "--jobs", "1", "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    report = json.loads((out / "report.json").read_text())
    assert report["n_clips"] == printed["n_clips"] == 24 and report["layout"] == "esc50"
    assert printed["models"]["mlp"]["mean_accuracy"] == report["models"]["mlp"]["mean_accuracy"] >= 0.9
    # the printed summary carries the paired comparison of report.json
    got, saved = printed["vs_baseline"], report["comparison"]
    assert got["baseline"] == saved["baseline"] == "mlp" and got["rule"] == saved["rule"]
    for key in ("b", "c", "mcnemar_p", "fold_difference", "fold_difference_mean", "fold_difference_ci95", "stronger"):
        assert got["kinds"]["logreg"][key] == saved["kinds"]["logreg"][key]
    assert (out / "mlp.onnx").is_file() and not (out / "ens.onnx").exists()
    assert main(["acoustic", "train", str(tmp_path / "absent"), "--layout", "esc50"]) == 2
    assert "dataset_not_found" in capsys.readouterr().err


def test_onnx_export_matches_sklearn(tmp_path):
    rels = ["freesound_ibm_max/rain.wav", "freesound_ibm_max/applause.wav", "freesound_ibm_max/train.wav"]
    xs, ys = [], []
    for k, rel in enumerate(rels):
        y = clip(rel)
        for i in range(5):
            xs.append(extract_features(y[i * SR:(i + 1) * SR], SR))
            ys.append(k)
    x, y = np.stack(xs), np.array(ys)
    for kind in ("mlp", "gbt"):
        est = make_estimator(kind, seed=0, n_samples=len(y)).fit(x, y)
        size = export_onnx(est, ["rain", "applause", "train"], tmp_path / f"{kind}.onnx", {"note": "test"})
        clf = Classifier.load(tmp_path / f"{kind}.onnx")
        assert size == (tmp_path / f"{kind}.onnx").stat().st_size and clf.metadata["note"] == "test"
        np.testing.assert_allclose(clf.predict_proba(x), est.predict_proba(x), atol=1e-4)
        top = clf.top_k(x[0], k=3)
        assert [p for _, p in top] == sorted((p for _, p in top), reverse=True)
        assert sum(p for _, p in top) == pytest.approx(1.0, abs=1e-5)
    with pytest.raises(InputError):
        clf.predict(np.zeros(5))
    (tmp_path / "junk.onnx").write_bytes(b"not a model")
    with pytest.raises(InputError) as err:
        Classifier.load(tmp_path / "junk.onnx")
    assert err.value.code == "bad_model_file"


def test_build_default_model_uses_only_open_licences(tmp_path):
    from workers.acoustic.train import build_default_model, redistributable_sources

    shared("manifest.csv")
    sources = redistributable_sources(AUDIO)
    with open(AUDIO / "manifest.csv", newline="") as f:
        licence = {r["path"]: r["license"] for r in csv.DictReader(f)}
    used = {str(p.relative_to(AUDIO)) for p, _, _ in sources}
    assert used and all("NC" not in licence[u] and "Sampling+" not in licence[u] for u in used)
    assert not any(u.startswith(("urbansound8k_sample/", "mikesmales_eval/", "scaper_fixtures/")) for u in used)
    report = build_default_model(AUDIO, tmp_path, seed=0, per_fold=1, folds=2, jobs=1)
    assert report["n_examples"] == 2 * len(report["labels"])
    assert set(report["sources"]["recorded"]) == used
    assert (tmp_path / "default.onnx").is_file() and (tmp_path / "report.json").is_file()
    assert list(report["models"]) == ["mlp", "mlpx", "logreg"]
    for kind, name in report["onnx_files"].items():
        assert Classifier.load(tmp_path / name).metadata["kind"] == kind


# ---------------------------------------------------------------- the shipped model


def test_default_model_ships_small_and_loads_fast():
    assert DEFAULT_MODEL.is_file() and DEFAULT_MODEL.stat().st_size < 5 * 1024**2
    t0 = time.perf_counter()
    clf = Classifier.load(DEFAULT_MODEL)
    assert time.perf_counter() - t0 < 2.0
    assert set(clf.labels) == {"applause", "birds", "car_horn", "crowd", "drilling", "engine_idling", "gun_shot",
                               "jackhammer", "rain", "siren", "thunder", "train"}
    report = json.loads((DEFAULT_MODEL.parent / "report.json").read_text())
    assert report["labels"] == list(clf.labels) and report["default_kind"] == clf.metadata["kind"]


def test_analyze_soundscape_labels_the_siren():
    clf = Classifier.load(DEFAULT_MODEL)
    events = analyze_clip(clip(f"{SOUNDSCAPES}/soundscape_20200501_22050.wav"), SR, clf)
    assert events and set(events[0]) == {"onset_s", "offset_s", "label", "confidence", "detection_score", "top"}
    assert abs(events[0]["onset_s"] - 2.0) <= 0.2 and events[0]["label"] == "siren"
    for e in events:
        assert 0.0 <= e["onset_s"] < e["offset_s"] <= 10.0 and 0.0 < e["confidence"] <= 1.0
        assert e["top"][0] == {"label": e["label"], "confidence": e["confidence"]}
    assert analyze_clip(clip(PARK), SR, clf) == []


def test_cli_analyze_prints_events(capsys):
    from workers.acoustic.cli import main

    path = shared("mikesmales_eval/siren_1.wav")
    assert main(["acoustic", "analyze", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["duration_s"] == pytest.approx(4.625, abs=0.01) and out["events"]
    assert out["events"][0]["label"] == "siren"
