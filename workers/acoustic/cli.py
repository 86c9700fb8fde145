"""The ``navtiles acoustic`` subcommands: train, build-default, analyze.

``add_parser(subparsers)`` registers them on the main ``navtiles`` parser; each sets ``func`` to a
function of the parsed arguments returning an exit code. ``main(argv)`` runs them standalone
(``python -m workers.acoustic.cli ...``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from workers.cli import run

REPO = Path(__file__).resolve().parents[2]


def _summary(report: dict) -> dict:
    return {kind: {"mean_accuracy": m["mean_accuracy"], "std_accuracy": m["std_accuracy"],
                   "fold_accuracy": m["fold_accuracy"]} for kind, m in report["models"].items()}


def _comparison(report: dict) -> dict | None:
    """The paired comparison with the baseline, per kind: McNemar b, c, p, the per-fold differences
    and their mean with its 95 % interval, and the rule's verdict."""
    comp = report.get("comparison")
    if comp is None:
        return None
    keys = ("b", "c", "mcnemar_p", "pooled_difference", "fold_difference", "fold_difference_mean",
            "fold_difference_ci95", "stronger")
    return {"baseline": comp["baseline"], "rule": comp["rule"],
            "kinds": {k: {key: v[key] for key in keys} for k, v in comp["kinds"].items()}}


#: what training needs beyond the base install (the ``train`` extra of pyproject.toml)
TRAIN_MODULES = ("sklearn", "skl2onnx", "onnx")


def require_train_extra(command: str) -> None:
    """Exit with one line naming the extra when a training module is missing (before any work starts)."""
    import importlib

    for name in TRAIN_MODULES:
        try:
            importlib.import_module(name)
        except ImportError:
            raise SystemExit(f"navtiles {command} needs the train extra ({name} is not installed): "
                             "pip install 'navtiles[train]'") from None


def cmd_train(args: argparse.Namespace) -> int:
    require_train_extra("acoustic train")
    from workers.acoustic.train import train

    out = Path(args.out) if args.out else Path(f"{Path(args.dataset_dir).resolve().name}-models")
    report = train(Path(args.dataset_dir), Path(out), layout=args.layout, kinds=tuple(args.models.split(",")),
                   seed=args.seed, jobs=args.jobs)
    print(json.dumps({"out": str(out), "n_clips": report["n_clips"], "n_missing": report["n_missing"],
                      "models": _summary(report), "vs_baseline": _comparison(report)},
                     indent=None if args.json else 1))
    return 0


def cmd_build_default(args: argparse.Namespace) -> int:
    require_train_extra("acoustic build-default")
    from workers.acoustic.train import build_default_model

    report = build_default_model(Path(args.shared), Path(args.out), seed=args.seed, per_fold=args.per_fold,
                                 jobs=args.jobs)
    ext = {k: v["accuracy"] for k, v in report["evaluation_only_clips"].items()}
    print(json.dumps({"out": str(args.out), "default_kind": report["default_kind"], "models": _summary(report),
                      "vs_baseline": _comparison(report), "evaluation_only_accuracy": ext},
                     indent=None if args.json else 1))
    return 0


def cmd_analyze(args: argparse.Namespace) -> int:
    from workers.acoustic.analyze import analyze_clip
    from workers.acoustic.audio import load_audio
    from workers.acoustic.models import Classifier

    samples, sr = load_audio(Path(args.file))
    events = analyze_clip(samples, sr, Classifier.load(Path(args.model)))
    print(json.dumps({"file": args.file, "duration_s": round(len(samples) / sr, 3), "events": events},
                     indent=None if args.json else 1))
    return 0


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``acoustic`` with its subcommands to an argparse subparsers object; returns its parser."""
    from workers.acoustic.models import DEFAULT_MODEL, MODELS_DIR

    a = subparsers.add_parser("acoustic", help="acoustic event detection and classification")
    asub = a.add_subparsers(dest="acoustic_command", required=True)

    t = asub.add_parser("train", help="cross-validate and export both classifiers on UrbanSound8K or ESC-50")
    t.add_argument("dataset_dir", help="UrbanSound8K folder (metadata/ + audio/foldN/) or ESC-50 (meta/ + audio/)")
    t.add_argument("--layout", choices=["urbansound8k", "esc50"], default="urbansound8k")
    t.add_argument("--out", help="output folder (default: <dataset name>-models)")
    t.add_argument("--models", default="mlp,logreg",
                   help="comma-separated model kinds: mlp (baseline), logreg (logistic regression on the extended "
                        "features), mlpx (the baseline MLP on the extended features), svm, ens (MLP + SVM soft "
                        "vote), gbt")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--jobs", type=int, default=2, help="processes for feature extraction")
    t.add_argument("--json", action="store_true")
    t.set_defaults(func=cmd_train)

    b = asub.add_parser("build-default", help="rebuild the shipped default model from redistributable audio")
    b.add_argument("--shared", default=str(REPO.parent / "shared" / "data" / "audio"),
                   help="the folder holding manifest.csv (default: ../shared/data/audio)")
    b.add_argument("--out", default=str(MODELS_DIR))
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--per-fold", type=int, default=24, help="examples per class and fold")
    b.add_argument("--jobs", type=int, default=2)
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_build_default)

    n = asub.add_parser("analyze", help="detect and classify the events of an audio file")
    n.add_argument("file")
    n.add_argument("--model", default=str(DEFAULT_MODEL))
    n.add_argument("--json", action="store_true")
    n.set_defaults(func=cmd_analyze)
    return a


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="navtiles")
    add_parser(p.add_subparsers(dest="command", required=True))
    return run(p, argv)


if __name__ == "__main__":
    sys.exit(main())
