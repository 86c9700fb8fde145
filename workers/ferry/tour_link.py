"""A planned tour flown through the radio link model and the ARQ protocol: what each sensor delivers.

The planners (:mod:`workers.ferry.planners`) work with a simple collection model: a sensor sends at its
``rate_bps`` whenever the aircraft is within ``comm_radius_m``. :func:`fly_tour` replays a tour's timed
path against the protocol instead: for every sensor, in the tour's order, the sensor's
:class:`~workers.ferry.arq.Sender` and the UAV's :class:`~workers.ferry.arq.Receiver` exchange real
frames over a half-duplex link whose frame loss grows with the slant distance
(:func:`workers.ferry.flyby.collect_along`), and what arrives is counted.

Each sensor gets its own link (:func:`sensor_link`): the shape and the packet share of the chosen
terrain's field-test fit (:data:`workers.ferry.link.LINKS`: open field or forest, empirical or
Shannon–Hartley), its distance parameter refitted so that the expected first-contact slant range is that
of the sensor's communication radius at the flight altitude, and its frame rate scaled from the field
calibration (frames at :data:`~workers.ferry.link.RATE_BPS` bit/s deliver 15 kbit/s on the overhead pass)
so that a pass delivers about the sensor's ``rate_bps``. Kept in range, the protocol delivers more than
that (no edge losses: about 1.5 times at 10 kbit/s with 256 B chunks); below a frame rate of about
7 kbit/s the ARQ's retransmission timers fire before the acks arrive and it sends every chunk about twice.

One link at a time, as the tour was planned: the UAV talks to sensor ``k`` from the moment it is done
with sensor ``k - 1`` until sensor ``k``'s file is complete, or, if it is not, until the contact timeout
(:attr:`~workers.ferry.arq.ArqConfig.contact_timeout_s`) after the tour's planned departure from it (or
the end of the path); then it moves on, and the sensor keeps the rest of its file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from workers.ferry.arq import ArqConfig
from workers.ferry.flyby import collect_along
from workers.ferry.link import LINKS, RATE_BPS, EmpiricalLink, Link, ShannonLink, fit_empirical, fit_shannon
from workers.ferry.tours import Sensor

ALTITUDE_M = 110.0
"""The dissertation's flight altitude above the sensors (the Ecosoar's field test)."""
PASS_KBIT_S = 15.0
"""What frames at RATE_BPS deliver to the 20 kB file of the field test's overhead pass (the link's
calibration): a sensor's ``rate_bps`` is read as what it delivers on such a pass."""
SAMPLE_STEP_S = 0.5
"""Spacing of the (time, distance) samples handed to the protocol simulation."""


@dataclass(frozen=True)
class SensorDelivery:
    sensor: str
    data_bytes: int
    bytes_delivered: int
    complete: bool
    session_start_s: float
    """When the UAV turned to this sensor (done with the previous one)."""
    session_end_s: float
    """When it moved on: the file complete, or the cut-off."""
    planned_depart_s: float
    completed_s: float | None
    frames_sent: int
    frames_delivered: int
    data_frames_sent: int
    data_frames_delivered: int
    effective_kbit_s: float

    @property
    def delivered_ratio(self) -> float:
        return self.bytes_delivered / self.data_bytes if self.data_bytes else 1.0


@lru_cache(maxsize=512)
def _fitted(kind: str, range_m: float, delivered: float, shape: float, rate_bps: float,
            latency_s: float) -> EmpiricalLink | ShannonLink:
    if kind == "empirical":
        return fit_empirical("sensor", range_m, delivered, slope=shape, rate_bps=rate_bps, latency_s=latency_s)
    return fit_shannon("sensor", range_m, delivered, shadowing_db=shape, rate_bps=rate_bps, latency_s=latency_s)


def sensor_link(sensor: Sensor, terrain: str = "open", altitude_m: float = ALTITUDE_M) -> Link:
    """The link of one sensor: ``terrain``'s model (a key of LINKS) with the sensor's range and rate."""
    if terrain not in LINKS:
        raise ValueError(f"unknown link {terrain!r}; use one of {', '.join(LINKS)}")
    base = LINKS[terrain]
    rate = sensor.rate_bps * RATE_BPS / (PASS_KBIT_S * 1000.0)
    slant = math.hypot(sensor.comm_radius_m, altitude_m)
    if isinstance(base, EmpiricalLink):
        link = _fitted("empirical", round(slant, 3), base.p_max, base.slope, rate, base.latency_s)
    else:
        assert isinstance(base, ShannonLink)
        link = _fitted("shannon", round(slant, 3), base.p_max, base.shadowing_db, rate, base.latency_s)
    return replace(link, name=f"{base.name}: {sensor.id}")


def fly_tour(path: np.ndarray, times: np.ndarray, ordered: list[Sensor], planned_departs: list[float], *,
             terrain: str = "open", altitude_m: float = ALTITUDE_M, chunk_bytes: int = 256, seed: int = 0,
             config: ArqConfig | None = None) -> list[SensorDelivery]:
    """Fly the timed path ((n, 2) metres, (n,) mission seconds, non-decreasing) and collect from the
    sensors in ``ordered`` (the tour's order) with the protocol; ``planned_departs`` are the tour's
    planned completion times. Seeded: the same inputs give the same deliveries."""
    path = np.asarray(path, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 2 or times.shape != (len(path),) or len(path) < 2:
        raise ValueError("path must be (n, 2) and times (n,) with n >= 2")
    if np.any(np.diff(times) < 0):
        raise ValueError("times must not decrease")
    if len(planned_departs) != len(ordered):
        raise ValueError("one planned departure per sensor")
    cfg = config or ArqConfig()
    t_end = float(times[-1])
    start = float(times[0])
    out: list[SensorDelivery] = []
    for k, (s, planned) in enumerate(zip(ordered, planned_departs, strict=True)):
        size = int(round(s.data_bytes))
        deadline = min(t_end, max(float(planned), start) + cfg.contact_timeout_s)
        if size == 0 or deadline - start < 1e-6:
            out.append(SensorDelivery(s.id, size, 0, size == 0, start, start, float(planned), start if size == 0 else None,
                                      0, 0, 0, 0, 0.0))
            continue
        n = max(2, int(math.ceil((deadline - start) / SAMPLE_STEP_S)) + 1)
        ts = np.linspace(start, deadline, n)
        xs, ys = np.interp(ts, times, path[:, 0]), np.interp(ts, times, path[:, 1])
        d = np.hypot(xs - s.x, ys - s.y)
        r = collect_along(ts, d, size, sensor_link(s, terrain, altitude_m), altitude_m=altitude_m,
                          chunk_bytes=chunk_bytes, seed=seed * 100_003 + k, config=cfg)
        done = r.transfer_end_s if r.complete else None
        end = float(done) if done is not None else deadline
        out.append(SensorDelivery(
            sensor=s.id, data_bytes=size, bytes_delivered=int(r.bytes_delivered), complete=bool(r.complete),
            session_start_s=start, session_end_s=end, planned_depart_s=float(planned), completed_s=done,
            frames_sent=r.frames_sent, frames_delivered=r.frames_delivered, data_frames_sent=r.data_frames_sent,
            data_frames_delivered=r.data_frames_delivered, effective_kbit_s=float(r.effective_kbit_s)))
        start = end
    return out


__all__ = ["ALTITUDE_M", "SensorDelivery", "fly_tour", "sensor_link"]
