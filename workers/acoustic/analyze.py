"""``analyze_clip``: detection then classification of each detected segment (what an audio job runs)."""

from __future__ import annotations

import numpy as np

from workers.acoustic.detect import DetectParams, detect_events
from workers.acoustic.models import Classifier


def analyze_clip(samples: np.ndarray, sr: int, classifier: Classifier, params: DetectParams = DetectParams(),
                 *, top_k: int = 3) -> list[dict]:
    """Detect events in a mono clip and classify each one.

    samples (n,) float at sr Hz. Returns one dict per detected segment, by onset:
    ``onset_s``, ``offset_s`` (within the clip), ``label`` and ``confidence`` (the classifier's most
    probable class and its probability), ``detection_score`` (the detector's mean correlation)
    and ``top`` (the top_k classes as ``{"label", "confidence"}``).
    """
    x = np.asarray(samples, dtype=np.float32)
    out = []
    for seg in detect_events(x, sr, params):
        a = max(0, int(np.floor(seg.onset_s * sr)))
        b = min(len(x), int(np.ceil(seg.offset_s * sr)))
        ranked = classifier.top_k(classifier.features(x[a:b], sr), k=top_k)
        out.append({
            "onset_s": seg.onset_s,
            "offset_s": seg.offset_s,
            "label": ranked[0][0],
            "confidence": round(ranked[0][1], 4),
            "detection_score": seg.score,
            "top": [{"label": lab, "confidence": round(p, 4)} for lab, p in ranked],
        })
    return out
