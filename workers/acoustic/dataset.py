"""Dataset layouts: UrbanSound8K (metadata CSV + foldN/ folders) and ESC-50 (meta/esc50.csv + audio/)."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

from schemas.errors import InputError

LAYOUTS = ("urbansound8k", "esc50")


@dataclass(frozen=True)
class Clip:
    """One labelled clip of a dataset; ``fold`` is the official cross-validation fold."""

    path: Path
    label: str
    fold: int


@dataclass(frozen=True)
class Listing:
    clips: list[Clip]
    missing: list[str]  # files the metadata names that are not on disk


def _first_existing(candidates: list[Path]) -> Path | None:
    return next((p for p in candidates if p.is_file()), None)


def _read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def _need(row: dict[str, str], cols: tuple[str, ...], meta: Path) -> None:
    absent = [c for c in cols if c not in row]
    if absent:
        raise InputError(f"{meta} lacks the column(s) {', '.join(absent)}.", code="bad_dataset_metadata",
                         details={"path": str(meta), "missing_columns": absent})


def read_urbansound8k(root: Path) -> Listing:
    """UrbanSound8K: ``metadata/UrbanSound8K.csv`` (or ``UrbanSound8K.csv``) with slice_file_name, fold,
    class; clips in ``audio/foldN/`` or ``foldN/``."""
    meta = _first_existing([root / "metadata" / "UrbanSound8K.csv", root / "UrbanSound8K.csv"])
    if meta is None:
        raise InputError(f"{root} has no metadata/UrbanSound8K.csv; is it an UrbanSound8K folder?",
                         code="dataset_not_found", details={"path": str(root)})
    clips, missing = [], []
    audio_root = root / "audio" if (root / "audio").is_dir() else root
    for row in _read_rows(meta):
        _need(row, ("slice_file_name", "fold", "class"), meta)
        path = audio_root / f"fold{int(row['fold'])}" / row["slice_file_name"]
        if path.is_file():
            clips.append(Clip(path, row["class"], int(row["fold"])))
        else:
            missing.append(str(path.relative_to(root)))
    return Listing(clips, missing)


def read_esc50(root: Path) -> Listing:
    """ESC-50: ``meta/esc50.csv`` with filename, fold, category; clips in ``audio/``."""
    meta = root / "meta" / "esc50.csv"
    if not meta.is_file():
        raise InputError(f"{root} has no meta/esc50.csv; is it an ESC-50 folder?", code="dataset_not_found",
                         details={"path": str(root)})
    clips, missing = [], []
    for row in _read_rows(meta):
        _need(row, ("filename", "fold", "category"), meta)
        path = root / "audio" / row["filename"]
        if path.is_file():
            clips.append(Clip(path, row["category"], int(row["fold"])))
        else:
            missing.append(str(path.relative_to(root)))
    return Listing(clips, missing)


def read_layout(root: Path, layout: str) -> Listing:
    """The clips of a dataset folder in one of :data:`LAYOUTS`; raises InputError when it has none."""
    root = Path(root)
    if layout == "urbansound8k":
        listing = read_urbansound8k(root)
    elif layout == "esc50":
        listing = read_esc50(root)
    else:
        raise InputError(f"unknown dataset layout '{layout}'; use one of {', '.join(LAYOUTS)}.",
                         code="bad_dataset_layout")
    if not listing.clips:
        raise InputError(f"none of the {len(listing.missing)} clips listed under {root} is on disk.",
                         code="dataset_empty", details={"missing_examples": listing.missing[:5]})
    return listing
