"""Per-key rate limits of the ingest and upload routes: one token bucket per (key, route group).

A bucket holds up to ``burst`` tokens and refills at ``rate_per_s``; each request takes one token, and
a request finding less than one is refused with 429 ``rate_limited`` and ``Retry-After`` (whole
seconds until a token is back). Only keys the route admits have buckets: no key is 401 and a key
of another role 403 whatever the rate. Requests count, not their size (a batch of reports is one request;
sizes have their own limits). The buckets live in the server process: ``navtiles serve --processes
N`` gives a key N times the rate, and a restart refills every bucket. Buckets are kept for valid keys
only, so there are at most as many as keys issued; past 10,000 the full ones are forgotten (a new
bucket starts full, so forgetting one changes no answer).

Routes take the limit as a dependency of their decorator, e.g.
``@router.post("/reports", dependencies=[RATE_REPORTS], responses={..., **RATE_LIMITED})``.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import Depends, Request

from schemas.auth import Identity
from schemas.errors import ErrorBody, NavtilesError
from server.dependencies import get_identity, required_roles
from server.settings import Settings

#: route groups and the settings that configure them (``NAVTILES_RATE_<GROUP>_PER_S`` / ``_BURST``)
GROUPS = ("reports", "audio", "uploads")
_MAX_BUCKETS = 10_000
_MAKE_LOCK = threading.Lock()


class RateLimitedError(NavtilesError):
    """A key over its rate on a route group: 429 with ``Retry-After``."""

    status = 429
    code = "rate_limited"

    def __init__(self, message: str, *, retry_after_s: int, details=None):
        super().__init__(message, details=details)
        self.headers = {"Retry-After": str(retry_after_s)}


@dataclass
class _Bucket:
    tokens: float
    stamp: float


class TokenBuckets:
    """Token buckets of one route group, one per key; thread-safe (sync routes run in a thread pool)."""

    def __init__(self, rate_per_s: float, burst: int, clock: Callable[[], float] = time.monotonic):
        self.rate_per_s = rate_per_s
        self.burst = burst
        self.clock = clock
        self._buckets: dict[str, _Bucket] = {}
        self._lock = threading.Lock()

    def take(self, key: str) -> float:
        """Take a token of ``key``'s bucket: 0.0 when there was one, else the seconds until there is."""
        if self.rate_per_s <= 0:
            return 0.0
        now = self.clock()
        with self._lock:
            b = self._buckets.get(key)
            if b is None:
                if len(self._buckets) >= _MAX_BUCKETS:
                    self._prune(now)
                b = self._buckets[key] = _Bucket(float(self.burst), now)
            else:
                b.tokens = min(float(self.burst), b.tokens + (now - b.stamp) * self.rate_per_s)
                b.stamp = now
            if b.tokens >= 1.0:
                b.tokens -= 1.0
                return 0.0
            return (1.0 - b.tokens) / self.rate_per_s

    def _prune(self, now: float) -> None:
        """Forget the buckets that have refilled (a new bucket starts full, so nothing changes for them)."""
        full = [k for k, b in self._buckets.items() if b.tokens + (now - b.stamp) * self.rate_per_s >= self.burst]
        for k in full:
            del self._buckets[k]


class RateLimits:
    """The buckets of every route group, from the settings."""

    def __init__(self, settings: Settings, clock: Callable[[], float] = time.monotonic):
        self.groups = {g: TokenBuckets(getattr(settings, f"rate_{g}_per_s"), getattr(settings, f"rate_{g}_burst"),
                                       clock) for g in GROUPS}

    def check(self, group: str, key_id: str) -> None:
        """RateLimitedError when ``key_id`` has no token left in ``group``."""
        buckets = self.groups[group]
        wait = buckets.take(key_id)
        if wait > 0:
            retry = max(1, math.ceil(wait))
            raise RateLimitedError(
                f"this key sends more than {buckets.rate_per_s:g} requests/s (bursts of {buckets.burst}) to the "
                f"{group} routes; send again in {retry} s", retry_after_s=retry,
                details={"group": group, "rate_per_s": buckets.rate_per_s, "burst": buckets.burst,
                         "retry_after_s": retry})


def rate_limits(request: Request) -> RateLimits:
    """The app's rate limits, made on first use."""
    state = request.app.state.navtiles
    limits = getattr(state, "rate_limits", None)
    if limits is None:
        with _MAKE_LOCK:
            limits = getattr(state, "rate_limits", None)
            if limits is None:
                limits = state.rate_limits = RateLimits(state.settings)
    return limits


def rate_limit(group: str) -> Callable[..., None]:
    """A dependency taking a token of the caller's bucket in ``group`` (401 first without a valid key)."""
    if group not in GROUPS:
        raise ValueError(f"unknown rate limit group {group!r}")

    def dependency(request: Request, identity: Annotated[Identity, Depends(get_identity)]) -> None:
        roles = required_roles(request.scope.get("route"))
        if roles is not None and identity.role not in roles:
            return  # the route's own role check answers 403; a key that may not use it has no bucket
        rate_limits(request).check(group, identity.key_id)

    return dependency


RATE_REPORTS = Depends(rate_limit("reports"))
RATE_AUDIO = Depends(rate_limit("audio"))
RATE_UPLOADS = Depends(rate_limit("uploads"))

#: the 429 of a rate-limited route, for its ``responses``
RATE_LIMITED: dict[int | str, dict[str, Any]] = {429: {"model": ErrorBody, "description": "the key is over its rate on this route group "
                      "(code rate_limited); send again after Retry-After seconds",
                      "headers": {"Retry-After": {"description": "whole seconds until the key may send again",
                                                  "schema": {"type": "integer", "minimum": 1}}}}}
