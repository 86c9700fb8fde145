"""Acoustic ground sensors: event detection, hand-crafted features, classifiers and their training.

Runtime entry points: :func:`load_audio`, :func:`detect_events`, :func:`analyze_clip`,
:class:`Classifier` (ONNX, run with onnxruntime) and :func:`default_classifier`. Training
(scikit-learn, skl2onnx) lives in :mod:`workers.acoustic.train`.
"""

from workers.acoustic.analyze import analyze_clip
from workers.acoustic.audio import load_audio
from workers.acoustic.detect import DetectParams, Segment, detect_events
from workers.acoustic.features import FEATURE_NAMES, extract_features
from workers.acoustic.models import DEFAULT_MODEL, Classifier, default_classifier

__all__ = ["DEFAULT_MODEL", "FEATURE_NAMES", "Classifier", "DetectParams", "Segment", "analyze_clip",
           "default_classifier", "detect_events", "extract_features", "load_audio"]
