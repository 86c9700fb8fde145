"""The classifiers: ONNX export of every kind, the choice of the shipped model, its recorded figures."""

from __future__ import annotations

import json
import time
import warnings

import numpy as np
import pytest
from test_acoustic import AUDIO, SR, shared

from schemas.errors import InputError
from workers.acoustic.augment import random_augment, random_eq
from workers.acoustic.features import N_EXTENDED, N_FEATURES, extract_extended_features
from workers.acoustic.models import (
    DEFAULT_KINDS,
    DEFAULT_MODEL,
    KIND_FEATURES,
    MODEL_KINDS,
    Classifier,
    export_onnx,
    make_estimator,
)
from workers.acoustic.synth import GENERATORS
from workers.acoustic.train import (
    STRONGER_ALPHA,
    columns,
    compare_with_baseline,
    cross_validate,
    mcnemar_exact,
    paired_comparison,
)


def _seeded_features(seed: int, per_class: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Extended features of synthesized events (every generator), per_class augmented examples each."""
    rng = np.random.default_rng(seed)
    labels = sorted(GENERATORS)
    xs, ys = [], []
    for k, lab in enumerate(labels):
        for _ in range(per_class):
            y = GENERATORS[lab](rng, SR, float(rng.uniform(1.0, 2.0)))
            xs.append(extract_extended_features(random_augment(y, SR, rng, eq=True), SR))
            ys.append(k)
    return np.stack(xs), np.array(ys), labels


@pytest.fixture(scope="module")
def seeded():
    return _seeded_features(0, 6), _seeded_features(1, 3)


@pytest.mark.parametrize("kind", MODEL_KINDS)
def test_onnx_predictions_equal_sklearn(kind, seeded, tmp_path):
    (x, y, labels), (x_new, _, _) = seeded
    x, x_new = columns(x, kind), columns(x_new, kind)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FutureWarning)  # nothing deprecated (SVC(probability=True) is gone)
        est = make_estimator(kind, seed=0, n_samples=len(y)).fit(x, y)
        size = export_onnx(est, labels, tmp_path / f"{kind}.onnx", {"kind": kind}, feature_set=KIND_FEATURES[kind])
    clf = Classifier.load(tmp_path / f"{kind}.onnx")
    assert size == (tmp_path / f"{kind}.onnx").stat().st_size and clf.labels == tuple(labels)
    assert clf.feature_set == KIND_FEATURES[kind] and clf.n_features == x.shape[1]
    assert x.shape[1] == (N_EXTENDED if KIND_FEATURES[kind] == "extended" else N_FEATURES)
    for feats in (x, x_new):
        p_onnx, p_skl = clf.predict_proba(feats), est.predict_proba(feats)
        np.testing.assert_allclose(p_onnx, p_skl, atol=1e-4)
        np.testing.assert_array_equal(p_onnx.argmax(axis=1), p_skl.argmax(axis=1))
        np.testing.assert_allclose(p_onnx.sum(axis=1), 1.0, atol=1e-5)


def test_estimators_are_deterministic(seeded):
    (x, y, _), (x_new, _, _) = seeded
    for kind in DEFAULT_KINDS:
        xk, xk_new = columns(x, kind), columns(x_new, kind)
        a = make_estimator(kind, seed=3, n_samples=len(y)).fit(xk, y).predict_proba(xk_new)
        b = make_estimator(kind, seed=3, n_samples=len(y)).fit(xk, y).predict_proba(xk_new)
        np.testing.assert_array_equal(a, b)


def test_classifier_reads_its_own_feature_set(seeded, tmp_path):
    import onnx

    (x, y, labels), _ = seeded
    for kind in ("mlp", "logreg"):
        est = make_estimator(kind, seed=0, n_samples=len(y)).fit(columns(x, kind), y)
        export_onnx(est, labels, tmp_path / f"{kind}.onnx", feature_set=KIND_FEATURES[kind])
    ext, base = Classifier.load(tmp_path / "logreg.onnx"), Classifier.load(tmp_path / "mlp.onnx")
    clip = GENERATORS["siren"](np.random.default_rng(7), SR, 1.5)
    np.testing.assert_array_equal(ext.features(clip, SR)[:N_FEATURES], base.features(clip, SR))
    assert ext.features(clip, SR).shape == (N_EXTENDED,) and base.features(clip, SR).shape == (N_FEATURES,)
    for clf, wrong in ((ext, x[:, :N_FEATURES]), (base, x)):
        with pytest.raises(InputError) as err:
            clf.predict_proba(wrong)
        assert err.value.code == "bad_features"
    # a model written before feature sets existed (no feature_set key) reads the dissertation's 434
    old = onnx.load(str(tmp_path / "mlp.onnx"))
    keep = [(p.key, p.value) for p in old.metadata_props if p.key != "feature_set"]
    del old.metadata_props[:]
    for k, v in keep:
        prop = old.metadata_props.add()
        prop.key, prop.value = k, v
    (tmp_path / "old.onnx").write_bytes(old.SerializeToString())
    legacy = Classifier.load(tmp_path / "old.onnx")
    assert legacy.feature_set == "dissertation" and "feature_set" not in legacy.metadata
    np.testing.assert_array_equal(legacy.predict_proba(x[:, :N_FEATURES]), base.predict_proba(x[:, :N_FEATURES]))
    # an unknown feature set is refused at load time
    bad = onnx.load(str(tmp_path / "mlp.onnx"))
    next(p for p in bad.metadata_props if p.key == "feature_set").value = "future"
    (tmp_path / "bad.onnx").write_bytes(bad.SerializeToString())
    with pytest.raises(InputError) as err:
        Classifier.load(tmp_path / "bad.onnx")
    assert err.value.code == "bad_model_file"


def test_random_eq_is_seeded_and_finite():
    rng = np.random.default_rng(5)
    x = rng.standard_normal(SR).astype(np.float32)
    a = random_eq(x, SR, np.random.default_rng(1))
    b = random_eq(x, SR, np.random.default_rng(1))
    assert a.shape == x.shape and a.dtype == np.float32 and np.isfinite(a).all()
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, random_eq(x, SR, np.random.default_rng(2)))


def test_choose_default_needs_cv_at_least_the_baseline():
    from workers.acoustic.train import choose_default

    cv = {"mlp": {"mean_accuracy": 0.90}, "svm": {"mean_accuracy": 0.89}, "ens": {"mean_accuracy": 0.91}}
    ext = {"mlp": {"accuracy": 0.25}, "svm": {"accuracy": 0.75}, "ens": {"accuracy": 0.5}}
    assert choose_default(cv, ext) == "ens"  # svm is better on the clips but worse in CV
    ext["ens"]["accuracy"] = 0.25
    assert choose_default(cv, ext) == "ens"  # tie on the clips: the higher CV mean
    cv["ens"]["mean_accuracy"] = 0.90
    assert choose_default(cv, ext) == "mlp"  # full tie: the baseline
    ext["mlp"]["accuracy"] = 0.3
    assert choose_default(cv, ext) == "mlp"


# ---------------------------------------------------------------- the paired comparison with the baseline


def test_mcnemar_exact_hand_computed():
    from scipy.stats import binomtest

    assert mcnemar_exact(0, 0) == 1.0  # no discordant pair: no evidence either way
    assert mcnemar_exact(10, 0) == 2 / 1024 == mcnemar_exact(0, 10)  # 2 · 0.5^10
    assert mcnemar_exact(1, 0) == 1.0  # 2 · 0.5, capped
    assert mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(3, 7) == 2 * (1 + 10 + 45 + 120) / 1024  # 2 · P(B ≤ 3), B ~ Bin(10, 1/2)
    assert mcnemar_exact(6, 0) == 2 / 64 and mcnemar_exact(6, 0) < STRONGER_ALPHA < mcnemar_exact(5, 0)
    for b in range(0, 25):
        for c in range(0, 25):
            assert mcnemar_exact(b, c) == mcnemar_exact(c, b)
            if b + c:
                assert mcnemar_exact(b, c) == pytest.approx(binomtest(b, b + c, 0.5).pvalue, rel=1e-12)
    with pytest.raises(ValueError):
        mcnemar_exact(-1, 2)


def test_paired_comparison_hand_computed():
    y = np.array([0, 1, 2, 0, 1, 2, 0, 1])
    folds = np.array([1, 1, 1, 1, 2, 2, 2, 2])
    base = np.array([0, 1, 0, 0, 1, 0, 1, 1])  # right on 0, 1, 3, 4, 7
    other = np.array([0, 1, 2, 1, 1, 2, 0, 1])  # right on all but 3
    r = paired_comparison(y, base, other, folds)
    assert (r["b"], r["c"], r["both_right"], r["both_wrong"]) == (1, 3, 4, 0)
    assert r["mcnemar_p"] == 2 * (1 + 4) / 16 == 0.625
    assert r["fold_difference"] == {"1": 0.0, "2": 0.5} and r["fold_difference_mean"] == 0.25
    assert r["fold_difference_sd"] == pytest.approx(np.std([0.0, 0.5], ddof=1), abs=1e-4)
    half = 12.706 * np.std([0.0, 0.5], ddof=1) / np.sqrt(2)  # t(0.975, 1 df) = 12.706
    assert r["fold_difference_ci95"] == pytest.approx([0.25 - half, 0.25 + half], abs=1e-3)
    assert r["pooled_difference"] == 0.25 and not r["stronger"]  # ahead, but p ≥ 0.05
    many = paired_comparison(np.zeros(20, int), np.r_[np.ones(10, int), np.zeros(10, int)], np.zeros(20, int),
                             np.arange(20) % 2 + 1)
    assert (many["b"], many["c"], many["mcnemar_p"]) == (0, 10, pytest.approx(2 / 1024, rel=1e-3))
    assert many["stronger"]
    worse = paired_comparison(np.zeros(20, int), np.zeros(20, int), np.r_[np.ones(10, int), np.zeros(10, int)],
                              np.arange(20) % 2 + 1)
    assert worse["mcnemar_p"] < STRONGER_ALPHA and not worse["stronger"]  # significant, but the wrong way


def _check_comparison(comp: dict, models: dict, y: np.ndarray, folds: np.ndarray, baseline: str = "mlp"):
    """The comparison's figures are those of the pooled held-out predictions it was computed from."""
    assert comp["baseline"] == baseline and comp["alpha"] == STRONGER_ALPHA
    assert set(comp["kinds"]) == set(models) - {baseline}
    base = np.array(models[baseline]["held_out_predictions"])
    assert base.shape == y.shape
    for kind, r in comp["kinds"].items():
        pred = np.array(models[kind]["held_out_predictions"])
        assert pred.shape == y.shape and pred.min() >= 0
        b = int(np.sum((base == y) & (pred != y)))
        c = int(np.sum((base != y) & (pred == y)))
        assert (r["b"], r["c"], r["n"]) == (b, c, len(y))
        assert r["both_right"] + r["both_wrong"] + b + c == len(y)
        assert r["mcnemar_p"] == pytest.approx(mcnemar_exact(b, c), rel=1e-3)
        assert r["pooled_accuracy"] == models[kind]["pooled_accuracy"]
        assert r["baseline_pooled_accuracy"] == models[baseline]["pooled_accuracy"]
        assert r["pooled_difference"] == pytest.approx((c - b) / len(y), abs=1e-4)
        # the confusion counts agree with the predictions
        counts = np.zeros_like(np.array(models[kind]["confusion"]["counts"]))
        np.add.at(counts, (y, pred), 1)
        assert counts.tolist() == models[kind]["confusion"]["counts"]
        fold_ids = sorted(models[kind]["fold_accuracy"])
        assert sorted(r["fold_difference"]) == fold_ids == [str(f) for f in sorted(set(folds.tolist()))]
        d = np.array([models[kind]["fold_accuracy"][f] - models[baseline]["fold_accuracy"][f] for f in fold_ids])
        np.testing.assert_allclose([r["fold_difference"][f] for f in fold_ids], d, atol=2e-4)
        assert r["fold_difference_mean"] == pytest.approx(d.mean(), abs=2e-4)
        lo, hi = r["fold_difference_ci95"]
        assert lo <= r["fold_difference_mean"] <= hi
        assert r["stronger"] == (c > b and r["mcnemar_p"] < STRONGER_ALPHA)


def test_cross_validation_reports_the_paired_comparison(seeded):
    (x, y, labels), _ = seeded
    folds = np.arange(len(y)) % 3 + 1
    cv = cross_validate(x, y, folds, labels, ("mlp", "logreg"), seed=0)
    comp = compare_with_baseline(cv, y, folds)
    _check_comparison(comp, cv, y, folds)
    assert compare_with_baseline(cv, y, folds, baseline="svm") is None
    assert compare_with_baseline({"mlp": cv["mlp"]}, y, folds)["kinds"] == {}  # nothing to compare
    # the kinds read the same folds: the same example is held out by both
    for kind in cv:
        pred = np.array(cv[kind]["held_out_predictions"])
        for f in (1, 2, 3):
            assert cv[kind]["fold_accuracy"][str(f)] == pytest.approx(np.mean(pred[folds == f] == y[folds == f]),
                                                                      abs=1e-4)


# ---------------------------------------------------------------- the shipped model


@pytest.fixture(scope="module")
def shipped():
    report = json.loads((DEFAULT_MODEL.parent / "report.json").read_text())
    return report, Classifier.load(DEFAULT_MODEL)


def test_shipped_report_compares_kinds_on_the_same_folds(shipped):
    from workers.acoustic.train import choose_default

    report, clf = shipped
    models = report["models"]
    assert list(models) == ["mlp", "mlpx", "logreg"] and report["folds"] == 5
    for m in models.values():
        assert list(m["fold_accuracy"]) == ["1", "2", "3", "4", "5"]
        accs = np.array(list(m["fold_accuracy"].values()))
        assert m["mean_accuracy"] == pytest.approx(accs.mean(), abs=1e-4)
        assert m["std_accuracy"] == pytest.approx(accs.std(), abs=1e-4)
        assert sum(c["support"] for c in m["per_class"].values()) == report["n_examples"]
        np.testing.assert_allclose(np.array(m["confusion"]["row_normalised"]).sum(axis=1), 1.0, atol=1e-3)
    best = report["default_kind"]
    assert best == clf.metadata["kind"] == choose_default(models, report["evaluation_only_clips"])
    assert models[best]["mean_accuracy"] >= models["mlp"]["mean_accuracy"]
    ext = report["evaluation_only_clips"]
    assert ext[best]["accuracy"] >= ext["mlp"]["accuracy"]
    assert json.loads(clf.metadata["cv_mean_accuracy"]) == models[best]["mean_accuracy"]


def test_shipped_real_clip_accuracy_is_what_it_records(shipped):
    from workers.acoustic.train import evaluate_external, evaluation_sources, redistributable_sources

    report, clf = shipped
    shared("manifest.csv")
    sources = evaluation_sources(AUDIO)
    trained = {p for p, _, _ in redistributable_sources(AUDIO)}
    assert sources and not trained & {p for p, _ in sources}
    got = evaluate_external(DEFAULT_MODEL, sources)
    assert got["n"] == json.loads(clf.metadata["evaluation_only_n"]) == 12
    assert got["accuracy"] == json.loads(clf.metadata["evaluation_only_accuracy"])
    assert got == report["evaluation_only_clips"][report["default_kind"]]


def test_shipped_model_is_small_and_fast(shipped):
    report, _ = shipped
    assert DEFAULT_MODEL.stat().st_size < 5 * 1024**2
    t0 = time.perf_counter()
    clf = Classifier.load(DEFAULT_MODEL)
    x = np.random.default_rng(0).standard_normal((60, clf.n_features)).astype(np.float32)
    p = clf.predict_proba(x)
    assert time.perf_counter() - t0 < 2.0 and p.shape == (60, len(report["labels"]))
    assert clf.feature_set == report["models"][report["default_kind"]]["feature_set"]


def test_shipped_report_carries_the_paired_comparison(shipped):
    report, _ = shipped
    y, folds = np.array(report["targets"]), np.array(report["fold_of"])
    assert len(y) == len(folds) == report["n_examples"]
    _check_comparison(report["comparison"], report["models"], y, folds)
    assert list(report["comparison"]["kinds"]) == ["mlpx", "logreg"]
