"""The radio link between a fly-by UAV and a ground sensor: frame loss and delivered rate against distance.

Two models of the probability that one frame arrives at slant distance ``d`` (metres), both with a
fixed radio rate (frames take ``latency_s + 8 * bytes / rate_bps`` on the air):

- :class:`EmpiricalLink`: ``p(d) = p_max / (1 + (d / d50_m) ** slope)``, a logistic in log-distance
  (what log-normal shadowing around a log-distance path loss looks like);
- :class:`ShannonLink`: a link budget (transmit power, antenna gains, free-space loss at 1 m, then
  ``10 n log10 d``), thermal noise in the radio's bandwidth, and Shannon–Hartley: a frame sent at the
  radio's air rate ``R`` arrives when the capacity ``B log2(1 + SNR)`` under log-normal shadowing (σ dB)
  reaches ``R``, i.e. ``p(d) = p_max * Φ((SNR(d) - (2^(R/B) - 1 in dB)) / σ)``.

Both are fitted per terrain (open field, occluded forest) to the fly-by field test (dissertation Table
4.4 and Figure 4.6, summarised in :data:`FIELD_TEST`): the distance parameter (``d50_m``, or the path-loss
exponent ``n``) so that the expected slant range at first contact of an aircraft approaching at 15 m/s
and 110 m, pinging every second, is the stated communication range, and ``p_max`` to the stated share of
packets delivered. The delivered rate ``rate_bps`` is calibrated by
:func:`workers.ferry.flyby.calibrate_rate_on_pass` so that simulated overhead passes collect the 20 kB
file at the stated 15 kbit/s (edge losses and retransmissions included). The shape (``slope``,
``shadowing_db``: how sharply the link fades at its edge) is only weakly determined by the table: the
forest's packet shortfall is mostly ``1 - 0.73``, less the open field's own losses at the edge of its
range; :func:`workers.ferry.flyby.fit_shape` sweeps it (bench/ferry_link.py reports the sweep).
:func:`fit_field_test` redoes the distance fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any, Protocol

import numpy as np
from scipy.special import ndtr

from tiles.tolerance import tol

ALTITUDE_M = 110.0
"""Flight altitude of the field test above the sensor."""
SPEED_MPS = 15.0
"""Airspeed of the field test's fixed-wing UAV."""
PING_INTERVAL_S = 1.0

FIELD_TEST = {
    "files_bytes": (1024, 20 * 1024),
    "throughput_kbit_s": (6.0, 15.0),
    "delivered_pct": (73.0, 100.0),
    "range_m": (635.0, 933.0),
    "forest_range_loss_max_pct": 35.0,
    "forest_fewer_packets_pct": (20.0, 30.0),
}
"""The fly-by field test as the chapter states it: a file size pair and the interval each figure spans
over the four runs (1 kB and 20 kB, open field and forest). The table's single cells are not in our
sources; the fit attributes the bounds: range 933 m and 100 % delivered to the open field, 635 m and
73 % to the forest, 15 kbit/s to the 20 kB file in the open field."""

TARGETS: dict[str, Any] = {
    "open": {"range_m": 933.0, "delivered": 1.00},
    "forest": {"range_m": 635.0, "delivered": 0.73},
    "throughput_kbit_s_20kB_open": 15.0,
}
"""The bounds of :data:`FIELD_TEST` the fit uses, attributed to their runs."""


class Link(Protocol):
    """What the fly-by simulation needs of a link model."""

    @property
    def name(self) -> str: ...

    @property
    def rate_bps(self) -> float: ...

    @property
    def latency_s(self) -> float: ...

    def packet_success(self, d_m): ...

    def frame_time(self, n_bytes: int) -> float: ...


@dataclass(frozen=True)
class EmpiricalLink:
    """``p(d) = p_max / (1 + (d / d50_m) ** slope)``; frames at ``rate_bps`` after ``latency_s``."""

    name: str
    d50_m: float
    slope: float = 24.0
    p_max: float = 1.0
    rate_bps: float = 27_159.0
    latency_s: float = 0.01

    def packet_success(self, d_m):
        d = np.maximum(np.asarray(d_m, dtype=np.float64), tol.length)
        return self.p_max / (1.0 + (d / self.d50_m) ** self.slope)

    def frame_time(self, n_bytes: int) -> float:
        return self.latency_s + 8.0 * n_bytes / self.rate_bps


def fspl_1m_db(freq_hz: float) -> float:
    """Free-space path loss at one metre, ``20 log10(4 π f / c)``."""
    return 20.0 * math.log10(4.0 * math.pi * freq_hz / 299_792_458.0)


@dataclass(frozen=True)
class ShannonLink:
    """Link budget + Shannon–Hartley under log-normal shadowing (the XBee-PRO 900HP's figures by default)."""

    name: str
    path_loss_exponent: float
    shadowing_db: float = 1.0
    p_max: float = 1.0
    tx_power_dbm: float = 24.0
    antenna_gains_dbi: float = 4.2
    freq_hz: float = 915e6
    bandwidth_hz: float = 200e3
    air_rate_bps: float = 200e3
    noise_figure_db: float = 6.0
    rate_bps: float = 27_159.0
    latency_s: float = 0.01

    @property
    def noise_dbm(self) -> float:
        return -174.0 + 10.0 * math.log10(self.bandwidth_hz) + self.noise_figure_db

    @property
    def snr_required_db(self) -> float:
        """The SNR at which Shannon capacity equals the air rate."""
        return 10.0 * math.log10(2.0 ** (self.air_rate_bps / self.bandwidth_hz) - 1.0)

    def snr_db(self, d_m):
        d = np.maximum(np.asarray(d_m, dtype=np.float64), 1.0)
        rx = self.tx_power_dbm + self.antenna_gains_dbi - fspl_1m_db(self.freq_hz) \
            - 10.0 * self.path_loss_exponent * np.log10(d)
        return rx - self.noise_dbm

    def capacity_bps(self, d_m):
        """Shannon–Hartley capacity at the mean SNR: ``B log2(1 + SNR)``."""
        return self.bandwidth_hz * np.log2(1.0 + 10.0 ** (self.snr_db(d_m) / 10.0))

    def packet_success(self, d_m):
        return self.p_max * ndtr((self.snr_db(d_m) - self.snr_required_db) / self.shadowing_db)

    def frame_time(self, n_bytes: int) -> float:
        return self.latency_s + 8.0 * n_bytes / self.rate_bps


def expected_contact_range(link: Link, *, altitude_m: float = ALTITUDE_M, speed_mps: float = SPEED_MPS,
                           ping_interval_s: float = PING_INTERVAL_S, start_m: float = 3000.0,
                           phases: int = 8) -> float:
    """Expected slant range at first contact of an aircraft flying straight at the sensor.

    Contact is the UAV hearing the sensor: a ping arrives and then at least one of the two frames
    the sensor answers with (Ack_Ping, Start_Transfer), probability ``p (1 - (1 - p)²)``; pings every
    ``ping_interval_s`` from ``start_m`` away, averaged over ``phases`` offsets of the ping clock.
    Conditional on contact before the overhead point.
    """
    step = speed_mps * ping_interval_s
    total = 0.0
    for k in range(phases):
        x = np.arange(start_m - step * k / phases, 0.0, -step)
        d = np.hypot(x, altitude_m)
        p = np.asarray(link.packet_success(d))
        q = p * (1.0 - (1.0 - p) ** 2)
        miss = np.concatenate(([1.0], np.cumprod(1.0 - q)[:-1]))
        first = q * miss
        total += float(np.sum(first * d) / max(np.sum(first), tol.tiny))
    return total / phases


def expected_goodput_bps(link: Link, d_m, chunk_bytes: int = 256) -> np.ndarray:
    """Delivered payload rate of back-to-back chunks at distance ``d_m`` (acks and repeats aside).

    Figure 4.6's "delivered against distance": every frame takes its air time, a fraction
    ``p(d)`` of them arrive; selective repeat wastes no air time on chunks already delivered.
    """
    from workers.ferry.frames import SEND_DATA_OVERHEAD

    return 8.0 * chunk_bytes / link.frame_time(chunk_bytes + SEND_DATA_OVERHEAD) * np.asarray(link.packet_success(d_m))


def _bisect(f, lo: float, hi: float, target: float, iters: int = 40) -> float:
    """x in [lo, hi] with f(x) = target for an increasing f."""
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if f(mid) < target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def fit_empirical(name: str, range_m: float, delivered: float, *, slope: float = 24.0,
                  rate_bps: float = 27_159.0, latency_s: float = 0.01) -> EmpiricalLink:
    """The :class:`EmpiricalLink` whose expected first-contact range is ``range_m``."""
    base = EmpiricalLink(name, 1000.0, slope, delivered, rate_bps, latency_s)
    d50 = _bisect(lambda v: expected_contact_range(replace(base, d50_m=v)), 50.0, 5000.0, range_m)
    return replace(base, d50_m=d50)


def fit_shannon(name: str, range_m: float, delivered: float, *, shadowing_db: float = 1.0,
                rate_bps: float = 27_159.0, latency_s: float = 0.01) -> ShannonLink:
    """The :class:`ShannonLink` whose expected first-contact range is ``range_m`` (fits ``n``)."""
    base = ShannonLink(name, 3.0, shadowing_db, delivered, rate_bps=rate_bps, latency_s=latency_s)
    # the range falls as n grows: bisect on -n
    n = -_bisect(lambda m: expected_contact_range(replace(base, path_loss_exponent=-m)), -8.0, -1.5, range_m)
    return replace(base, path_loss_exponent=n)


# Fitted by fit_field_test(); the rate by workers.ferry.flyby.calibrate_rate_on_pass, the shapes swept
# by workers.ferry.flyby.fit_shape (bench/ferry_link.py redoes all three; tests check the refit).
SLOPE = 24.0
"""Shape of :class:`EmpiricalLink`: the link fades from 92 % to 10 % between 0.9 and 1.1 × ``d50_m``."""
SHADOWING_DB = 1.0
"""Shape of :class:`ShannonLink` (σ of the log-normal shadowing, dB): the sharpest of the sweep, the
one whose forest shortfall comes closest to the stated 20–30 %."""
RATE_BPS = 27_159.0
"""Delivered frame rate (bytes on the air × 8 per second) at which overhead passes collect 20 kB at
15 kbit/s in the open field."""
LATENCY_S = 0.01
"""Per-frame turnaround (radio and serial hand-offs), assumed."""

OPEN_FIELD = EmpiricalLink("open field", d50_m=920.56, slope=SLOPE, p_max=1.0, rate_bps=RATE_BPS, latency_s=LATENCY_S)
FOREST = EmpiricalLink("forest", d50_m=649.95, slope=SLOPE, p_max=0.73, rate_bps=RATE_BPS, latency_s=LATENCY_S)
OPEN_FIELD_SHANNON = ShannonLink("open field (Shannon-Hartley)", path_loss_exponent=3.75894, shadowing_db=SHADOWING_DB, p_max=1.0,
                                 rate_bps=RATE_BPS, latency_s=LATENCY_S)
FOREST_SHANNON = ShannonLink("forest (Shannon-Hartley)", path_loss_exponent=3.96230, shadowing_db=SHADOWING_DB, p_max=0.73,
                             rate_bps=RATE_BPS, latency_s=LATENCY_S)
LINKS = {"open": OPEN_FIELD, "forest": FOREST, "open_shannon": OPEN_FIELD_SHANNON,
         "forest_shannon": FOREST_SHANNON}


def fit_field_test(rate_bps: float = RATE_BPS, latency_s: float = LATENCY_S, slope: float = SLOPE,
                   shadowing_db: float = SHADOWING_DB) -> dict[str, Link]:
    """Refit the four models of :data:`LINKS` to :data:`TARGETS` (the shapes given)."""
    out: dict[str, Link] = {}
    for terrain, label in (("open", "open field"), ("forest", "forest")):
        t = TARGETS[terrain]
        out[terrain] = fit_empirical(label, t["range_m"], t["delivered"], slope=slope, rate_bps=rate_bps,
                                     latency_s=latency_s)
        out[f"{terrain}_shannon"] = fit_shannon(f"{label} (Shannon-Hartley)", t["range_m"], t["delivered"],
                                                shadowing_db=shadowing_db, rate_bps=rate_bps, latency_s=latency_s)
    return out
