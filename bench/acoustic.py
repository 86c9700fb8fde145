"""Acoustic pipeline speed and detection quality.

Prints one JSON object: model load time, detection and detection + classification time per minute
of audio, model load + detection + classification of one minute from a cold process's view (a minute made of the real soundscapes of ../shared when present, else synthesized
events over coloured noise), and the class-agnostic event-based F1 on the scaper soundscapes.

    python bench/acoustic.py [--json] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from workers.acoustic.analyze import analyze_clip  # noqa: E402
from workers.acoustic.audio import load_audio, resample  # noqa: E402
from workers.acoustic.detect import DetectParams, detect_events  # noqa: E402
from workers.acoustic.metrics import read_annotation_jams, relabel, total_scores  # noqa: E402
from workers.acoustic.models import DEFAULT_MODEL, Classifier  # noqa: E402
from workers.acoustic.synth import GENERATORS, coloured_noise  # noqa: E402

SR = 22050
SOUNDSCAPES = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "audio" / "scaper_fixtures" / "soundscapes"
NAMES = ("soundscape", "reverb_soundscape", "bgonly_soundscape")


def minute_of_audio(rng: np.random.Generator) -> tuple[np.ndarray, str]:
    """60 s at SR: the soundscapes repeated, or synthesized events over pink noise."""
    if all((SOUNDSCAPES / f"{n}_20200501_22050.wav").is_file() for n in NAMES):
        parts = []
        for n in NAMES:
            y, sr = load_audio(SOUNDSCAPES / f"{n}_20200501_22050.wav")
            parts.append(resample(y, sr, SR))
        return np.tile(np.concatenate(parts), 2)[: 60 * SR], "scaper soundscapes x2"
    x = 0.02 * coloured_noise(rng, 60 * SR, 1.0)
    t = 1.0
    for name in list(GENERATORS) * 2:
        ev = GENERATORS[name](rng, SR, 2.0) * 0.1
        s = int(t * SR)
        if s + len(ev) >= len(x):
            break
        x[s:s + len(ev)] += ev
        t += 4.5
    return x, "synthesized events over pink noise"


def best_of(repeat: int, fn, *args):
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        times.append(time.perf_counter() - t0)
    return out, min(times)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--json", action="store_true", help="print only the JSON object")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    audio, source = minute_of_audio(rng)
    minutes = len(audio) / SR / 60.0

    t0 = time.perf_counter()
    clf = Classifier.load(DEFAULT_MODEL)
    load_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    clf.features(audio[: 2 * SR], SR)
    first_features_s = time.perf_counter() - t0
    _, features_s = best_of(args.repeat, clf.features, audio[: 4 * SR], SR)

    segs, detect_s = best_of(args.repeat, detect_events, audio, SR, DetectParams())
    events, analyze_s = best_of(args.repeat, analyze_clip, audio, SR, clf)
    feats = np.stack([clf.features(audio[: 2 * SR], SR)] * 32)
    _, predict_s = best_of(args.repeat, clf.predict_proba, feats)

    result = {
        "audio": source,
        "audio_s": round(len(audio) / SR, 2),
        "model": DEFAULT_MODEL.name,
        "model_kind": clf.metadata.get("kind"),
        "model_feature_set": clf.feature_set,
        "n_features": clf.n_features,
        "model_bytes": DEFAULT_MODEL.stat().st_size,
        "model_load_s": round(load_s, 4),
        "first_feature_call_s": round(first_features_s, 4),
        "features_s_per_4s_clip": round(features_s, 4),
        "detect_s_per_min": round(detect_s / minutes, 4),
        "detect_and_classify_s_per_min": round(analyze_s / minutes, 4),
        "load_detect_classify_s_per_min": round((load_s + analyze_s) / minutes, 4),
        "segments_per_min": round(len(events) / minutes, 1),
        "onnx_predict_ms_per_vector": round(1000 * predict_s / len(feats), 4),
    }
    if source.startswith("scaper"):
        pairs = []
        for n in NAMES:
            y, sr = load_audio(SOUNDSCAPES / f"{n}_20200501_22050.wav")
            est = [(s.onset_s, s.offset_s, "event") for s in detect_events(y, sr)]
            pairs.append((relabel(read_annotation_jams(SOUNDSCAPES / f"{n}_20200501_22050.jams")), est))
        scores = total_scores(pairs)
        result["soundscape_event_f1"] = scores.as_dict()
        result["bgonly_events"] = len(pairs[2][1])
    if not args.json:
        print(f"{len(segs)} segments in {result['audio_s']} s of {source}", file=sys.stderr)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
