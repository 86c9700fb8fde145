"""Classifiers on the hand-crafted features: the baseline MLP, logistic regression on the extended
features, an RBF SVM, a soft vote, gradient boosting; ONNX export and runtime. Every kind
standardises each feature first. :data:`KIND_FEATURES` gives the feature set each kind reads.

* ``mlp``: the sensor's classifier, a multilayer perceptron with two hidden layers of 256 ReLU units
  (Adam, L2 1e-3), on the dissertation's 434 features.
* ``logreg``: multinomial logistic regression (L2, C = 1, L-BFGS) on the extended 644 features.
* ``mlpx``: the ``mlp`` architecture on the extended features (separates the effect of the
  features from that of the model).
* ``svm``: a support-vector machine with an RBF kernel (C = 10, γ = 1 / (d · var)), probabilities
  from sigmoid calibration of its decision function over 5 internal folds (``CalibratedClassifierCV``).
* ``ens``: the soft vote (mean of the class probabilities) of ``mlp`` and ``svm``.
* ``gbt``: gradient-boosted decision trees (depth-3 trees, 0.1 learning rate, row subsampling 0.8,
  √d features per split).

Training needs scikit-learn and skl2onnx; running a model needs only onnxruntime and numpy
(:class:`Classifier`), so a Raspberry Pi class device can classify with the exported ``.onnx`` file.
The class names and the feature layout travel inside the ONNX file as metadata.
"""

from __future__ import annotations

import json
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from schemas.errors import InputError
from workers.acoustic.features import FEATURE_SETS, FEATURE_VERSION, extract_feature_set

MODEL_KINDS = ("mlp", "logreg", "mlpx", "svm", "ens", "gbt")
#: The feature set (a key of FEATURE_SETS) each kind is trained on.
KIND_FEATURES = {"mlp": "dissertation", "logreg": "extended", "mlpx": "extended", "svm": "dissertation",
                 "ens": "dissertation", "gbt": "dissertation"}
#: The kinds the command line trains when none are named: the baseline and the stronger model.
DEFAULT_KINDS = ("mlp", "logreg")


def kind_features(kind: str) -> str:
    """The feature set a model kind reads; InputError for an unknown kind."""
    if kind not in KIND_FEATURES:
        raise InputError(f"unknown model kind '{kind}'; use one of {', '.join(MODEL_KINDS)}.", code="bad_model_kind")
    return KIND_FEATURES[kind]
MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = MODELS_DIR / "default.onnx"


def make_estimator(kind: str, seed: int = 0, n_samples: int | None = None):
    """An unfitted scikit-learn pipeline (standardisation + classifier) of the given kind."""
    from sklearn.neural_network import MLPClassifier
    from sklearn.pipeline import Pipeline
    from sklearn.preprocessing import StandardScaler

    def mlp():
        return MLPClassifier(hidden_layer_sizes=(256, 256), activation="relu", solver="adam", alpha=1e-3,
                             batch_size=min(64, n_samples or 64), learning_rate_init=1e-3, max_iter=300,
                             random_state=seed)

    def svm():
        from sklearn.calibration import CalibratedClassifierCV
        from sklearn.svm import SVC

        return CalibratedClassifierCV(SVC(C=10.0, kernel="rbf", gamma="scale"), method="sigmoid", cv=5)

    if kind in ("mlp", "mlpx"):
        clf = mlp()
    elif kind == "logreg":
        from sklearn.linear_model import LogisticRegression

        clf = LogisticRegression(C=1.0, max_iter=3000)
    elif kind == "svm":
        clf = svm()
    elif kind == "ens":
        from sklearn.ensemble import VotingClassifier

        clf = VotingClassifier([("mlp", mlp()), ("svm", svm())], voting="soft", flatten_transform=False)
    elif kind == "gbt":
        from sklearn.ensemble import GradientBoostingClassifier

        clf = GradientBoostingClassifier(n_estimators=150, learning_rate=0.1, max_depth=3, subsample=0.8,
                                         max_features="sqrt", random_state=seed)
    else:
        raise InputError(f"unknown model kind '{kind}'; use one of {', '.join(MODEL_KINDS)}.", code="bad_model_kind")
    return Pipeline([("scale", StandardScaler()), ("clf", clf)])


def export_onnx(estimator, labels: list[str], path: Path, metadata: dict | None = None,
                feature_set: str = "dissertation") -> int:
    """Write a fitted pipeline (trained on integer targets 0..len(labels)−1) as ONNX; returns its size.

    The graph has one input ``features`` (batch, d) float32, d the size of ``feature_set``, and a
    ``probabilities`` output (batch, len(labels)); ``labels``, ``feature_version``, ``feature_set``,
    ``n_features`` and ``metadata`` are stored as metadata properties.
    """
    from skl2onnx import convert_sklearn
    from skl2onnx.common.data_types import FloatTensorType

    clf = estimator.steps[-1][1]
    if list(clf.classes_) != list(range(len(labels))):
        raise ValueError("the estimator must be fitted on integer targets 0..len(labels)-1, all present")
    n_features = len(FEATURE_SETS[feature_set])
    with warnings.catch_warnings():
        # skl2onnx 1.20's SVC converter reads probA_/probB_, deprecated by scikit-learn 1.9 (empty here:
        # the SVM's probabilities come from CalibratedClassifierCV, not from SVC(probability=True))
        warnings.filterwarnings("ignore", message=".*probA_|.*probB_", category=FutureWarning)
        onx = convert_sklearn(estimator, initial_types=[("features", FloatTensorType([None, n_features]))],
                              options={id(clf): {"zipmap": False}}, target_opset=17)
    meta = {"labels": json.dumps(list(labels)), "feature_version": str(FEATURE_VERSION),
            "feature_set": feature_set, "n_features": str(n_features)}
    for k, v in (metadata or {}).items():
        meta[k] = v if isinstance(v, str) else json.dumps(v)
    for k, v in meta.items():
        prop = onx.metadata_props.add()
        prop.key, prop.value = k, v
    data = onx.SerializeToString()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_bytes(data)
    tmp.replace(path)
    return len(data)


class Classifier:
    """An exported model run with onnxruntime. ``labels`` are the class names, in output order;
    ``feature_set`` the feature vector it reads (models without the key read the dissertation's)."""

    def __init__(self, session, labels: list[str], metadata: dict[str, str]):
        self._session = session
        self.labels: tuple[str, ...] = tuple(labels)
        self.metadata = metadata
        self.feature_set: str = metadata.get("feature_set", "dissertation")
        self.n_features = len(FEATURE_SETS[self.feature_set])
        outputs = [o.name for o in session.get_outputs()]
        self._prob_name = "probabilities" if "probabilities" in outputs else outputs[-1]
        self._input_name = session.get_inputs()[0].name

    @classmethod
    def load(cls, path: Path | str = DEFAULT_MODEL) -> Classifier:
        """Open an ``.onnx`` model written by :func:`export_onnx`; InputError if it is not one."""
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise InputError(f"no model file at {path}.", code="model_not_found", details={"path": str(path)})
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        try:
            session = ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for corrupt files
            raise InputError(f"{path} is not a loadable ONNX model ({exc}).", code="bad_model_file") from exc
        meta = dict(session.get_modelmeta().custom_metadata_map)
        if ("labels" not in meta or meta.get("feature_version") != str(FEATURE_VERSION)
                or meta.get("feature_set", "dissertation") not in FEATURE_SETS):
            raise InputError(f"{path} lacks class labels or was made for another feature layout "
                             f"(version {meta.get('feature_version')}, set {meta.get('feature_set', 'dissertation')}; "
                             f"expected version {FEATURE_VERSION}, one of {', '.join(FEATURE_SETS)}); retrain it.",
                             code="bad_model_file")
        return cls(session, json.loads(meta["labels"]), meta)

    def features(self, samples: np.ndarray, sr: int) -> np.ndarray:
        """The feature vector this model reads, of a clip (n,) at sr: (n_features,) float32."""
        return extract_feature_set(samples, sr, self.feature_set)

    def predict_proba(self, features: np.ndarray) -> np.ndarray:
        """features (n, n_features) or (n_features,) → class probabilities (n, len(labels)) float32."""
        x = np.asarray(features, dtype=np.float32)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n_features:
            raise InputError(f"features must have shape (n, {self.n_features}) for this model's "
                             f"{self.feature_set} feature set, got {x.shape}.", code="bad_features")
        if not np.isfinite(x).all():
            raise InputError("features contain NaN or infinite values.", code="bad_features")
        probs = self._session.run([self._prob_name], {self._input_name: x})[0]
        return np.asarray(probs, dtype=np.float32)

    def predict(self, features: np.ndarray) -> tuple[str, float]:
        """The most probable class of one feature vector (n_features,) and its probability."""
        p = self.predict_proba(features)[0]
        i = int(np.argmax(p))
        return self.labels[i], float(p[i])

    def top_k(self, features: np.ndarray, k: int = 3) -> list[tuple[str, float]]:
        """The k most probable classes of one feature vector, most probable first."""
        p = self.predict_proba(features)[0]
        order = np.argsort(-p, kind="stable")[: max(1, k)]
        return [(self.labels[i], float(p[i])) for i in order]


@lru_cache(maxsize=1)
def default_classifier() -> Classifier:
    """The shipped default model (loaded once per process)."""
    return Classifier.load(DEFAULT_MODEL)
