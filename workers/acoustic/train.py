"""Training and evaluation: leave-one-fold-out cross-validation of the models, reports, ONNX export.

``train`` reads an UrbanSound8K or ESC-50 folder; ``build_default_model`` rebuilds the shipped
default model from redistributable material only (see docs/acoustic.md).

Outputs in ``out_dir``: ``report.json`` (per model: accuracy per held-out fold, mean and standard
deviation, per-class precision/recall/F1 and support, the row-normalised confusion matrix),
``confusion_<kind>.json`` and, when matplotlib is installed, ``confusion_<kind>.png``, and one
``<kind>.onnx`` per model fitted on every fold. ``report.json`` also holds each model's pooled
held-out predictions and the paired comparison of every kind with the baseline on the same folds
(:func:`compare_with_baseline`: exact McNemar test, per-fold differences).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import re
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from schemas.errors import InputError
from workers.acoustic.audio import load_audio, resample
from workers.acoustic.augment import active_span, distance_and_reverb, random_augment
from workers.acoustic.dataset import Clip, read_layout
from workers.acoustic.features import FEATURE_SETS, FEATURE_SR, FEATURE_VERSION, extract_extended_features
from workers.acoustic.models import DEFAULT_KINDS, export_onnx, kind_features, make_estimator
from workers.acoustic.synth import DURATIONS, GENERATORS

Progress = Callable[[str, float], None]

#: Redistributable clips of ../shared/data/audio/manifest.csv and the class each one trains.
REDISTRIBUTABLE_LABELS = {
    "rain": "rain", "thunder": "thunder", "car_engine": "engine_idling", "train": "train",
    "crowd_cheering": "crowd", "birds": "birds", "bird_robin": "birds", "applause": "applause",
}
#: Recorded classes whose clips also serve as backgrounds for the other classes' examples.
BACKGROUND_CLASSES = ("rain", "train", "engine_idling", "crowd")
#: Licences (prefixes of the manifest's licence column) that allow redistribution of a model trained on the clip.
OPEN_LICENCES = ("CC BY (", "CC BY 3.0", "CC0", "Public domain")
#: Clips used only to evaluate the default model (non-commercial or unstated licences), with their class.
EVALUATION_LABELS = {
    "siren": "siren", "car_horn": "car_horn", "gun_shot": "gun_shot", "gunshots": "gun_shot",
    "engine_idling": "engine_idling", "drilling": "drilling", "jackhammer": "jackhammer",
}


def _noop(_stage: str, _fraction: float) -> None:
    return None


def _clip_features(path: str) -> np.ndarray | str:
    try:
        y, sr = load_audio(path)
        return extract_extended_features(y, sr)
    except InputError as exc:
        return f"{exc.code}: {exc.message}"


def extract_clips(clips: Sequence[Clip], jobs: int = 1, progress: Progress = _noop) -> tuple[np.ndarray, list[int], dict]:
    """Extended feature vectors of the readable clips: (X (m, N_EXTENDED), indices into clips, {path: error})."""
    paths = [str(c.path) for c in clips]
    results: list[np.ndarray | str] = []
    if jobs > 1 and len(paths) > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for i, r in enumerate(pool.map(_clip_features, paths, chunksize=8)):
                results.append(r)
                progress("features", (i + 1) / len(paths))
    else:
        for i, p in enumerate(paths):
            results.append(_clip_features(p))
            progress("features", (i + 1) / len(paths))
    keep = [i for i, r in enumerate(results) if not isinstance(r, str)]
    errors = {paths[i]: r for i, r in enumerate(results) if isinstance(r, str)}
    x = np.stack([results[i] for i in keep]) if keep else np.zeros((0, 0), dtype=np.float32)
    return x, keep, errors


def class_metrics(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int) -> dict:
    """Counts confusion (n, n), its row-normalised form, and per-class precision/recall/F1/support."""
    cm = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(cm, (y_true, y_pred), 1)
    support = cm.sum(axis=1)
    predicted = cm.sum(axis=0)
    tp = np.diag(cm).astype(np.float64)
    precision = np.divide(tp, predicted, out=np.zeros(n_classes), where=predicted > 0)
    recall = np.divide(tp, support, out=np.zeros(n_classes), where=support > 0)
    f1 = np.divide(2 * precision * recall, precision + recall, out=np.zeros(n_classes), where=(precision + recall) > 0)
    norm = np.divide(cm, support[:, None], out=np.zeros(cm.shape), where=support[:, None] > 0)
    return {"counts": cm, "normalised": norm, "precision": precision, "recall": recall, "f1": f1, "support": support}


def columns(x: np.ndarray, kind: str) -> np.ndarray:
    """The columns of extended feature vectors x (n, N_EXTENDED) that a model kind reads (its feature
    set is a prefix of the extended layout)."""
    d = len(FEATURE_SETS[kind_features(kind)])
    if x.shape[1] < d:
        raise ValueError(f"kind {kind!r} reads {d} features, x has {x.shape[1]}")
    return x[:, :d]


def cross_validate(x: np.ndarray, y: np.ndarray, folds: np.ndarray, labels: Sequence[str],
                   kinds: Sequence[str] = DEFAULT_KINDS, seed: int = 0, progress: Progress = _noop) -> dict:
    """Leave-one-fold-out evaluation of each model kind on the same folds.

    x (n, N_EXTENDED) extended features (each kind reads its own feature set, :func:`columns`),
    y (n,) integer classes, folds (n,) fold ids. Returns, per kind, the accuracy
    of each held-out fold, their mean and standard deviation, the pooled accuracy, the held-out
    prediction of every example (``held_out_predictions``, in the order of x) and the pooled
    per-class metrics and confusion matrix.
    """
    fold_ids = sorted(int(f) for f in np.unique(folds))
    if len(fold_ids) < 2:
        raise InputError("cross-validation needs at least two folds.", code="too_few_folds")
    out = {}
    steps = len(kinds) * len(fold_ids)
    done = 0
    for kind in kinds:
        xk = columns(x, kind)
        pred = np.full(len(y), -1)
        per_fold = {}
        for f in fold_ids:
            test = folds == f
            train_idx = ~test
            est = make_estimator(kind, seed, n_samples=int(train_idx.sum()))
            present = np.unique(y[train_idx])
            remap = {int(c): i for i, c in enumerate(present)}
            est.fit(xk[train_idx], np.array([remap[int(c)] for c in y[train_idx]]))
            pred[test] = present[est.predict(xk[test])]
            per_fold[str(f)] = round(float(np.mean(pred[test] == y[test])), 4)
            done += 1
            progress(f"cv {kind}", done / steps)
        m = class_metrics(y, pred, len(labels))
        accs = np.array(list(per_fold.values()))
        out[kind] = {
            "feature_set": kind_features(kind),
            "fold_accuracy": per_fold,
            "mean_accuracy": round(float(accs.mean()), 4),
            "std_accuracy": round(float(accs.std()), 4),
            "pooled_accuracy": round(float(np.mean(pred == y)), 4),
            "held_out_predictions": pred.tolist(),
            "per_class": {lab: {"precision": round(float(m["precision"][i]), 4), "recall": round(float(m["recall"][i]), 4),
                                "f1": round(float(m["f1"][i]), 4), "support": int(m["support"][i])}
                          for i, lab in enumerate(labels)},
            "confusion": {"labels": list(labels), "row_normalised": np.round(m["normalised"], 4).tolist(),
                          "counts": m["counts"].tolist()},
        }
    return out


#: A kind is "stronger than the baseline" when its pooled held-out accuracy is higher and the exact
#: two-sided McNemar test on the pooled held-out predictions gives p below this level.
STRONGER_ALPHA = 0.05


def mcnemar_exact(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value of b and c discordant pairs (b: the first model right and the
    second wrong, c: the reverse): P(min(B, C) ≤ min(b, c)) doubled, capped at 1, for B ~ Binomial(b + c, 1/2).
    Computed with exact integers, so b = 10, c = 0 gives exactly 2 / 1024; b = c = 0 gives 1."""
    b, c = int(b), int(c)
    if b < 0 or c < 0:
        raise ValueError("discordant counts must be non-negative")
    n = b + c
    if n == 0:
        return 1.0
    term = tail = 1  # C(n, 0)
    for i in range(1, min(b, c) + 1):
        term = term * (n - i + 1) // i  # C(n, i), exactly
        tail += term
    return min(1.0, 2 * tail / 2**n)


def _t_quantile_975(df: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, df))


def paired_comparison(y: np.ndarray, pred_base: np.ndarray, pred_other: np.ndarray, folds: np.ndarray,
                      alpha: float = STRONGER_ALPHA) -> dict:
    """Paired comparison of two models' held-out predictions (n,) of the same examples y (n,), with
    folds (n,) the fold each example was held out in.

    ``b`` = examples the baseline gets right and the other model wrong, ``c`` = the reverse;
    ``mcnemar_p`` = :func:`mcnemar_exact`; ``fold_difference`` = per fold, the other model's accuracy
    minus the baseline's, with their mean, sample standard deviation and the 95 % Student-t interval
    of the mean (k − 1 degrees of freedom, k folds); ``stronger`` = pooled accuracy higher and p < alpha.
    """
    y, pred_base, pred_other, folds = (np.asarray(a) for a in (y, pred_base, pred_other, folds))
    base_right, other_right = pred_base == y, pred_other == y
    b = int(np.sum(base_right & ~other_right))
    c = int(np.sum(~base_right & other_right))
    p = mcnemar_exact(b, c)
    fold_ids = sorted(int(f) for f in np.unique(folds))
    diffs = np.array([np.mean(other_right[folds == f]) - np.mean(base_right[folds == f]) for f in fold_ids])
    k = len(diffs)
    mean = float(diffs.mean())
    if k >= 2:
        sd = float(diffs.std(ddof=1))
        half = _t_quantile_975(k - 1) * sd / math.sqrt(k)
        ci = [round(mean - half, 4), round(mean + half, 4)]
        sd_r = round(sd, 4)
    else:
        ci, sd_r = None, None
    base_acc, other_acc = float(np.mean(base_right)), float(np.mean(other_right))
    return {
        "n": int(len(y)), "b": b, "c": c, "both_right": int(np.sum(base_right & other_right)),
        "both_wrong": int(np.sum(~base_right & ~other_right)),
        "mcnemar_p": float(f"{p:.4g}"),
        "pooled_accuracy": round(other_acc, 4), "baseline_pooled_accuracy": round(base_acc, 4),
        "pooled_difference": round(other_acc - base_acc, 4),
        "fold_difference": {str(f): round(float(d), 4) for f, d in zip(fold_ids, diffs, strict=True)},
        "fold_difference_mean": round(mean, 4), "fold_difference_sd": sd_r, "fold_difference_ci95": ci,
        "stronger": bool(other_acc > base_acc and p < alpha),
    }


def compare_with_baseline(cv: dict, y: np.ndarray, folds: np.ndarray, baseline: str = "mlp",
                          alpha: float = STRONGER_ALPHA) -> dict | None:
    """:func:`paired_comparison` of every kind of a :func:`cross_validate` result with the baseline,
    from their ``held_out_predictions``; None when the baseline was not evaluated."""
    if baseline not in cv:
        return None
    base = np.asarray(cv[baseline]["held_out_predictions"])
    kinds = {k: paired_comparison(y, base, np.asarray(m["held_out_predictions"]), folds, alpha)
             for k, m in cv.items() if k != baseline}
    return {
        "baseline": baseline, "alpha": alpha,
        "rule": f"stronger than {baseline} = higher pooled held-out accuracy and exact two-sided McNemar p < {alpha}",
        "kinds": kinds,
    }


def report_json(report: dict) -> str:
    """report.json's text: indented JSON with every list of numbers on one line."""
    text = json.dumps(report, indent=1)
    return re.sub(r"\[\s*(-?[\d.eE+-]+(?:,\s*-?[\d.eE+-]+)*)\s*\]",
                  lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]", text)


def plot_confusion(matrix: np.ndarray, labels: Sequence[str], title: str, path: Path) -> bool:
    """Write the row-normalised matrix (n, n) as a PNG; False when matplotlib is not installed."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    n = len(labels)
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * n, 1.0 + 0.55 * n), dpi=90)
    ax.imshow(matrix, cmap="Blues", vmin=0.0, vmax=1.0)
    ax.set_xticks(range(n), labels, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n), labels, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=9)
    for i in range(n):
        for j in range(n):
            if matrix[i, j] >= 0.005:
                ax.text(j, i, f"{matrix[i, j]:.2f}", ha="center", va="center", fontsize=6,
                        color="white" if matrix[i, j] > 0.5 else "black")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def write_outputs(out_dir: Path, cv: dict, labels: Sequence[str], title: str) -> list[str]:
    """confusion_<kind>.json (+ .png) per model; returns the file names written."""
    names = []
    for kind, res in cv.items():
        (out_dir / f"confusion_{kind}.json").write_text(json.dumps(res["confusion"], indent=1))
        names.append(f"confusion_{kind}.json")
        png = out_dir / f"confusion_{kind}.png"
        acc = res["mean_accuracy"]
        if plot_confusion(np.array(res["confusion"]["row_normalised"]), labels, f"{title}: {kind}, mean fold accuracy {acc:.3f}", png):
            names.append(png.name)
    return names


def fit_and_export(x: np.ndarray, y: np.ndarray, labels: Sequence[str], kinds: Sequence[str], out_dir: Path,
                   seed: int, metadata: dict) -> dict[str, int]:
    """Fit each kind on all of x (extended features) and export it as <kind>.onnx; returns the file
    sizes in bytes."""
    sizes = {}
    for kind in kinds:
        est = make_estimator(kind, seed, n_samples=len(y))
        est.fit(columns(x, kind), y)
        sizes[kind] = export_onnx(est, list(labels), out_dir / f"{kind}.onnx", {**metadata, "kind": kind},
                                  feature_set=kind_features(kind))
    return sizes


def train(dataset_dir: Path, out_dir: Path, layout: str = "urbansound8k", *, kinds: Sequence[str] = DEFAULT_KINDS,
          seed: int = 0, jobs: int = 1, progress: Progress = _noop) -> dict:
    """Cross-validate both models on a dataset's official folds, write the reports and the ONNX models.

    dataset_dir: an UrbanSound8K (``metadata/UrbanSound8K.csv`` + ``audio/foldN/``) or ESC-50
    (``meta/esc50.csv`` + ``audio/``) folder. Clips listed but absent, or unreadable, are skipped and
    counted in the report. Returns the report (also written to out_dir/report.json).
    """
    listing = read_layout(Path(dataset_dir), layout)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    x, keep, errors = extract_clips(listing.clips, jobs=jobs, progress=progress)
    clips = [listing.clips[i] for i in keep]
    if len(clips) < 2:
        raise InputError("fewer than two readable clips: nothing to train on.", code="dataset_empty",
                         details={"errors": dict(list(errors.items())[:5])})
    labels = sorted({c.label for c in clips})
    index = {lab: i for i, lab in enumerate(labels)}
    y = np.array([index[c.label] for c in clips])
    folds = np.array([c.fold for c in clips])
    cv = cross_validate(x, y, folds, labels, kinds, seed, progress)
    files = write_outputs(out_dir, cv, labels, f"{layout} leave-one-fold-out")
    meta = {"trained_on": f"{layout}: {Path(dataset_dir).name}", "seed": seed}
    sizes = fit_and_export(x, y, labels, kinds, out_dir, seed, meta)
    report = {
        "layout": layout, "dataset": str(dataset_dir), "labels": labels, "n_clips": len(clips),
        "n_missing": len(listing.missing), "n_unreadable": len(errors), "folds": sorted(set(folds.tolist())),
        "feature_version": FEATURE_VERSION, "seed": seed, "targets": y.tolist(), "fold_of": folds.tolist(),
        "models": cv, "comparison": compare_with_baseline(cv, y, folds),
        "files": files + [f"{k}.onnx" for k in kinds], "onnx_bytes": sizes,
    }
    (out_dir / "report.json").write_text(report_json(report))
    return report


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _manifest(shared_audio_dir: Path) -> list[dict[str, str]]:
    path = Path(shared_audio_dir) / "manifest.csv"
    if not path.is_file():
        raise InputError(f"{path} is missing; point shared_audio_dir at ../shared/data/audio.", code="dataset_not_found")
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def redistributable_sources(shared_audio_dir: Path) -> list[tuple[Path, str, str]]:
    """(path, class, licence) of the manifest's clips whose licence allows redistribution, checked by sha256."""
    out = []
    for row in _manifest(shared_audio_dir):
        lab = REDISTRIBUTABLE_LABELS.get(row["label"])
        if lab is None or not row["license"].startswith(OPEN_LICENCES) or "NC" in row["license"]:
            continue
        path = Path(shared_audio_dir) / row["path"]
        if _sha256(path) != row["sha256"]:
            raise InputError(f"{path} does not match the manifest's sha256.", code="dataset_corrupt")
        out.append((path, lab, row["license"]))
    return out


def evaluation_sources(shared_audio_dir: Path) -> list[tuple[Path, str]]:
    """(path, class) of the manifest's clips used only to evaluate the default model."""
    out = []
    for row in _manifest(shared_audio_dir):
        lab = EVALUATION_LABELS.get(row["label"])
        path = Path(shared_audio_dir) / row["path"]
        if lab is not None and path.suffix in (".wav", ".ogg", ".flac") and path.is_file():
            out.append((path, lab))
    return out


#: Version of the default model's augmentation recipe, recorded in its metadata: 2 = reverberation
#: on 70 % of the synthesized examples and 30 % of the recorded crops, and a random channel response
#: (EQ) on every example; 1 = no reverberation of recorded crops and no EQ.
AUGMENT_VERSION = 2


def _default_item(args: tuple) -> np.ndarray:
    kind, payload, backgrounds, seed_seq, version = args
    rng = np.random.default_rng(seed_seq)
    if kind == "synth":
        label = payload
        lo, hi = DURATIONS[label]
        clip = GENERATORS[label](rng, FEATURE_SR, float(rng.uniform(lo, hi)))
        if rng.uniform() < 0.7:
            clip = distance_and_reverb(clip, FEATURE_SR, rng)
    else:
        region = payload
        length = int(min(len(region), rng.uniform(1.0, 4.0) * FEATURE_SR))
        s = int(rng.integers(0, max(1, len(region) - length + 1)))
        clip = region[s:s + length]
        if version >= 2 and rng.uniform() < 0.3:
            clip = distance_and_reverb(clip, FEATURE_SR, rng)
    return extract_extended_features(random_augment(clip, FEATURE_SR, rng, backgrounds, eq=version >= 2), FEATURE_SR)


def default_dataset(shared_audio_dir: Path, seed: int = 0, per_fold: int = 24, folds: int = 5,
                    jobs: int = 1, augment_version: int = AUGMENT_VERSION
                    ) -> tuple[np.ndarray, list[str], np.ndarray, dict]:
    """The default model's training set: (X (n, N_EXTENDED), class per row, fold per row, sources).

    Recorded classes: each recording is cut into ``folds`` contiguous regions and fold f draws its
    augmented 1–4 s crops from region f only, and the backgrounds mixed into fold f come from
    region f too, so every augmented copy of a stretch of source audio is in one fold only (the
    folds are grouped by source audio). Synthesized classes: every example has its own random
    parameters, and 70 % of them are placed at a distance in a reverberant street
    (:func:`distance_and_reverb`); with ``augment_version`` ≥ 2, 30 % of the recorded crops are too.
    A class with both (engine_idling) alternates recorded and synthesized examples. Every example
    is then augmented by :func:`random_augment` (with a random channel response from version 2),
    half the time over a fold-f excerpt of another class's recording (:data:`BACKGROUND_CLASSES`).
    Every class has per_fold examples per fold.
    """
    root = np.random.SeedSequence(seed)
    recorded: dict[str, list[np.ndarray]] = {}
    licences = {}
    for path, lab, lic in redistributable_sources(shared_audio_dir):
        y, sr = load_audio(path)
        y = resample(y, sr, FEATURE_SR)
        a, b = active_span(y, FEATURE_SR, top_db=40.0)
        recorded.setdefault(lab, []).append(y[a:b])
        licences[str(Path(path).relative_to(shared_audio_dir))] = {"class": lab, "licence": lic}
    jobs_list: list[tuple[str, Any, list[np.ndarray], np.random.SeedSequence, int]] = []  # (kind, label or clip region, backgrounds, seed, augmentation version)
    labels, fold_of = [], []
    classes = sorted(set(recorded) | set(GENERATORS))
    seeds = iter(root.spawn(len(classes) * folds * per_fold))

    def region(src: np.ndarray, f: int) -> np.ndarray:
        step = len(src) // folds
        return src[f * step:(f + 1) * step]

    for lab in classes:
        for f in range(folds):
            # backgrounds: the same fold's region of the other classes' recordings
            bgs = [region(src, f) for other in BACKGROUND_CLASSES if other != lab for src in recorded.get(other, [])]
            for i in range(per_fold):
                # a class both recorded and synthesized (engine_idling) alternates the two
                if lab in GENERATORS and (lab not in recorded or i % 2 == 1):
                    jobs_list.append(("synth", lab, bgs, next(seeds), augment_version))
                else:
                    src = recorded[lab][(i // 2 if lab in GENERATORS else i) % len(recorded[lab])]
                    jobs_list.append(("real", region(src, f), bgs, next(seeds), augment_version))
                labels.append(lab)
                fold_of.append(f + 1)
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            feats = list(pool.map(_default_item, jobs_list, chunksize=8))
    else:
        feats = [_default_item(j) for j in jobs_list]
    sources = {"recorded": licences, "synthesized": sorted(GENERATORS)}
    return np.stack(feats), labels, np.array(fold_of), sources


def evaluate_external(classifier_path: Path, sources: Sequence[tuple[Path, str]]) -> dict:
    """Accuracy of an exported model on clips it never saw, restricted to the classes it knows: the
    overall accuracy, the clips right per true class (``per_class``: {class: {"n", "correct"}}) and
    every clip's prediction."""
    from workers.acoustic.models import Classifier

    clf = Classifier.load(classifier_path)
    rows: list[dict[str, Any]] = []
    for path, lab in sources:
        if lab not in clf.labels:
            continue
        y, sr = load_audio(path)
        a, b = active_span(y, sr)
        pred, conf = clf.predict(clf.features(y[a:b], sr))
        rows.append({"clip": path.name, "true": lab, "predicted": pred, "confidence": round(conf, 4)})
    acc = float(np.mean([r["true"] == r["predicted"] for r in rows])) if rows else float("nan")
    per_class: dict[str, dict[str, int]] = {}
    for r in rows:
        c = per_class.setdefault(r["true"], {"n": 0, "correct": 0})
        c["n"] += 1
        c["correct"] += int(r["true"] == r["predicted"])
    return {"n": len(rows), "accuracy": round(acc, 4), "per_class": dict(sorted(per_class.items())), "clips": rows}


#: Candidates for the default model, the baseline first; ``mlpx`` (the baseline's network on the
#: extended features) is there to separate what the features bring from what the model brings.
DEFAULT_MODEL_KINDS = ("mlp", "mlpx", "logreg")


def choose_default(cv: dict, external: dict, baseline: str = "mlp") -> str:
    """The kind shipped as default.onnx: the one with the highest held-out real-clip accuracy among
    the kinds whose mean grouped-CV accuracy is at least the baseline's (ties: higher CV mean, then
    the baseline); the baseline when no other kind qualifies."""
    base_cv = cv[baseline]["mean_accuracy"]
    ok = [k for k in cv if cv[k]["mean_accuracy"] >= base_cv]
    return max(ok, key=lambda k: (external[k]["accuracy"], cv[k]["mean_accuracy"], k == baseline))


def build_default_model(shared_audio_dir: Path, out_dir: Path, seed: int = 0, *, per_fold: int = 24,
                        folds: int = 5, jobs: int | None = None, kinds: Sequence[str] = DEFAULT_MODEL_KINDS,
                        progress: Progress = _noop) -> dict:
    """Rebuild the default model from redistributable clips (augmented) and synthesized events.

    Cross-validates every kind on the same grouped folds (a fold's examples are cut from its own
    stretch of each recording, or synthesized afresh, so no source audio is in two folds), exports
    each one fitted on all folds, scores the exported models on the evaluation-only clips of the
    manifest (non-commercial / unstated licences; never trained on) and ships
    :func:`choose_default`'s pick as default.onnx, with both accuracies in its metadata. Returns the
    report (also out_dir/report.json).
    """
    shared_audio_dir = Path(shared_audio_dir)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = jobs or min(2, os.cpu_count() or 1)
    progress("synthesize and extract", 0.0)
    x, names, fold_of, sources = default_dataset(shared_audio_dir, seed, per_fold, folds, jobs)
    progress("synthesize and extract", 1.0)
    labels = sorted(set(names))
    index = {lab: i for i, lab in enumerate(labels)}
    y = np.array([index[n] for n in names])
    cv = cross_validate(x, y, fold_of, labels, kinds, seed, progress)
    files = write_outputs(out_dir, cv, labels, "default model, grouped 5-fold CV")
    meta = {"trained_on": "redistributable clips (CC BY / CC0 / public domain) augmented + synthesized events",
            "seed": seed, "augment_version": AUGMENT_VERSION}
    sizes = fit_and_export(x, y, labels, kinds, out_dir, seed, meta)
    external = {k: evaluate_external(out_dir / f"{k}.onnx", evaluation_sources(shared_audio_dir)) for k in kinds}
    best = choose_default(cv, external, kinds[0])
    _add_metadata(out_dir / f"{best}.onnx", out_dir / "default.onnx", {
        "cv_mean_accuracy": cv[best]["mean_accuracy"], "cv_std_accuracy": cv[best]["std_accuracy"],
        "evaluation_only_accuracy": external[best]["accuracy"], "evaluation_only_n": external[best]["n"]})
    (out_dir / f"{best}.onnx").unlink()
    exported = {k: ("default.onnx" if k == best else f"{k}.onnx") for k in kinds}
    report = {
        "labels": labels, "n_examples": len(y), "per_fold": per_fold, "folds": folds, "seed": seed,
        "feature_version": FEATURE_VERSION, "augment_version": AUGMENT_VERSION, "default_kind": best,
        "sources": sources, "targets": y.tolist(), "fold_of": fold_of.tolist(), "models": cv,
        "comparison": compare_with_baseline(cv, y, fold_of, kinds[0]),
        "evaluation_only_clips": external, "onnx_bytes": sizes,
        "onnx_files": exported, "files": files + list(exported.values()),
    }
    (out_dir / "report.json").write_text(report_json(report))
    return report


def _add_metadata(src: Path, dst: Path, extra: dict) -> None:
    """Copy an ONNX model from src to dst with extra metadata properties (JSON-encoded values)."""
    import onnx

    model = onnx.load(str(src))
    for k, v in extra.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = k, v if isinstance(v, str) else json.dumps(v)
    dst.write_bytes(model.SerializeToString())
