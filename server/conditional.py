"""Conditional GETs and content codings of the tile routes (RFC 9110 §13.1.2, §12.5.3): one set of rules
for the tileset's files, the cell, delta and upgrade GLBs and their fast path."""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from tiles.compress import ENCODERS

#: preference among equally acceptable codings (smallest first); identity last
PREFERENCE: tuple[str, ...] = (*[e for e in ("br", "zstd", "gzip") if e in ENCODERS], "identity")
#: a tile needs a key and its URL names a cell or a file, not its bytes (a rebuild changes them): no shared
#: cache may keep it, and a client revalidates with its ETag (a 304)
CACHE_CONTROL = "private, max-age=0, must-revalidate"

_ENTITY_TAG = re.compile(r'\s*(?:W/)?("[^"]*")\s*(?:,|$)')


def negotiate(accept_encoding: str | None, codings: Sequence[str] = PREFERENCE) -> str:
    """The content coding of ``codings`` (in order of preference, ``identity`` among them) to send for
    an ``Accept-Encoding`` header: the coding of highest q, ties broken by the order of ``codings``.
    ``q=0`` refuses a coding; identity not named (and not covered by ``*``) is acceptable below every
    named coding; when nothing is acceptable, identity is sent anyway (RFC 9110 §12.5.3 lets a server
    ignore the header rather than answer 406)."""
    if not accept_encoding or not accept_encoding.strip():
        return "identity"
    q: dict[str, float] = {}
    for part in accept_encoding.split(","):
        token, _, params = part.strip().partition(";")
        token = token.strip().lower()
        if not token:
            continue
        weight = 1.0
        for p in params.split(";"):
            name, _, value = p.strip().partition("=")
            if name.strip().lower() == "q":
                try:
                    weight = min(max(float(value), 0.0), 1.0)
                except ValueError:
                    weight = 0.0
        q[token] = weight
    star = q.get("*")

    def weight_of(coding: str) -> float:
        if coding in q:
            return q[coding]
        if star is not None:
            return star
        return 1e-6 if coding == "identity" else 0.0

    order = list(codings)
    best = max(order, key=lambda c: (weight_of(c), -order.index(c)))
    return best if weight_of(best) > 0 else "identity"


def etag_matches(if_none_match: str, tag: str) -> bool:
    """Whether an ``If-None-Match`` value matches the entity tag ``tag``: ``*``, or a tag of its list
    equal to ``tag`` by weak comparison (``W/`` ignored on either side; the quotes are part of a tag)."""
    if if_none_match.strip() == "*":
        return True
    own = tag[2:] if tag.startswith("W/") else tag
    return any(m[1] == own for m in _ENTITY_TAG.finditer(if_none_match))


@dataclass(frozen=True)
class Selected:
    """What to answer a GET of a resource: the coding, its representation's ETag, and whether the
    client's copy is current (a 304)."""

    coding: str
    etag: str
    not_modified: bool

    def headers(self, cache_control: str = CACHE_CONTROL) -> dict[str, str]:
        """The headers of both the 200 and the 304, in the order the routes send them."""
        return {"ETag": self.etag, "Cache-Control": cache_control, "Vary": "Accept-Encoding"}


def select(accept_encoding: str | None, if_none_match: str | None, etag_of: Callable[[str], str],
           codings: Sequence[str] = PREFERENCE) -> Selected:
    """The negotiated coding, the ETag of that representation (``etag_of(coding)``) and the
    ``If-None-Match`` verdict."""
    coding = negotiate(accept_encoding, codings)
    tag = etag_of(coding)
    return Selected(coding, tag, bool(if_none_match and etag_matches(if_none_match, tag)))
