"""Event-based detection scores with sed_eval's conventions, and annotation reading.

An estimated event matches a reference event of the same label when
|onset_ref − onset_est| ≤ t_collar and |offset_ref − offset_est| ≤ max(t_collar,
percentage_of_length · (offset_ref − onset_ref)). Each reference and each estimate is used at most
once; the pairing maximises the number of matches (a maximum bipartite matching, sed_eval's
"optimal" matching). Precision = TP / N_est, recall = TP / N_ref, F1 = 2·TP / (N_ref + N_est),
summed over all files and labels (sed_eval's overall, micro-averaged figures).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

#: An event: (onset_s, offset_s, label).
Event = tuple[float, float, str]


@dataclass(frozen=True)
class EventScores:
    n_ref: int
    n_est: int
    tp: int

    @property
    def precision(self) -> float:
        return self.tp / self.n_est if self.n_est else (1.0 if self.n_ref == 0 else 0.0)

    @property
    def recall(self) -> float:
        return self.tp / self.n_ref if self.n_ref else 1.0

    @property
    def f1(self) -> float:
        total = self.n_ref + self.n_est
        return 2.0 * self.tp / total if total else 1.0

    def __add__(self, other: EventScores) -> EventScores:
        return EventScores(self.n_ref + other.n_ref, self.n_est + other.n_est, self.tp + other.tp)

    def as_dict(self) -> dict:
        return {"n_ref": self.n_ref, "n_est": self.n_est, "tp": self.tp, "precision": round(self.precision, 4),
                "recall": round(self.recall, 4), "f1": round(self.f1, 4)}


def _matches(ref: Event, est: Event, t_collar: float, percentage_of_length: float) -> bool:
    if ref[2] != est[2]:
        return False
    if abs(ref[0] - est[0]) > t_collar:
        return False
    return abs(ref[1] - est[1]) <= max(t_collar, percentage_of_length * (ref[1] - ref[0]))


def _max_matching(adj: list[list[int]], n_right: int) -> int:
    """Size of a maximum bipartite matching; adj[i] lists the right nodes left node i may take."""
    owner = [-1] * n_right

    def augment(i: int, seen: list[bool]) -> bool:
        for j in adj[i]:
            if not seen[j]:
                seen[j] = True
                if owner[j] < 0 or augment(owner[j], seen):
                    owner[j] = i
                    return True
        return False

    return sum(augment(i, [False] * n_right) for i in range(len(adj)))


def event_scores(reference: Sequence[Event], estimated: Sequence[Event], *, t_collar: float = 0.2,
                 percentage_of_length: float = 0.5) -> EventScores:
    """Event-based TP / N_ref / N_est of one file (see the module docstring for the rule)."""
    adj = [[j for j, est in enumerate(estimated) if _matches(ref, est, t_collar, percentage_of_length)]
           for ref in reference]
    return EventScores(len(reference), len(estimated), _max_matching(adj, len(estimated)))


def total_scores(pairs: Iterable[tuple[Sequence[Event], Sequence[Event]]], **kw) -> EventScores:
    """Sum of :func:`event_scores` over (reference, estimated) pairs, one per file."""
    out = EventScores(0, 0, 0)
    for ref, est in pairs:
        out = out + event_scores(ref, est, **kw)
    return out


def relabel(events: Iterable[Event], label: str = "event") -> list[Event]:
    """The same events under one label, for class-agnostic detection scores."""
    return [(on, off, label) for on, off, _ in events]


def read_annotation_txt(path: Path) -> list[Event]:
    """A tab-separated ``onset offset label`` file (any line ends) → events sorted by onset."""
    events = []
    for line in Path(path).read_text().splitlines():
        parts = line.strip().split("\t") if "\t" in line else line.split()
        if len(parts) < 3:
            continue
        events.append((float(parts[0]), float(parts[1]), parts[2].strip()))
    return sorted(events)


def read_annotation_jams(path: Path) -> list[Event]:
    """The foreground events of a scaper .jams file (namespace ``scaper``) → events sorted by onset."""
    import json

    doc = json.loads(Path(path).read_text())
    events = []
    for ann in doc.get("annotations", []):
        if ann.get("namespace") != "scaper":
            continue
        for obs in ann.get("data", []):
            value = obs.get("value", {})
            if value.get("role") == "foreground":
                events.append((float(obs["time"]), float(obs["time"]) + float(obs["duration"]), str(value["label"])))
    return sorted(events)
