"""The protocol over the link along a timed aircraft track: what a pass collects from one ground sensor.

:func:`simulate_collection` runs the sensor's :class:`~workers.ferry.arq.Sender` and the UAV's
:class:`~workers.ferry.arq.Receiver` over a half-duplex radio channel: one frame on the air at a time,
first come first served; a frame takes :meth:`Link.frame_time` of its bytes and arrives with the link's
:meth:`Link.packet_success` at the slant distance of the middle of its transmission. Every frame goes
through the real stack: encoded (Table 4.2), wrapped in an XBee Transmit Request (0x10) at the sender's
serial port, unwrapped from a Receive Packet (0x90) at the other end and decoded. A pass can continue a
previous one (``resume=``): both sides keep what they hold and only missing chunks are sent.
:func:`collect_along` is the same for a sequence of ``(time, distance-to-sensor)`` samples, the call a
tour simulation makes per sensor.
"""

from __future__ import annotations

import copy
import math
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from tiles.tolerance import tol
from workers.ferry import xbee
from workers.ferry.arq import ArqConfig, Receiver, Sender
from workers.ferry.frames import Message, SendData, StartTransfer, decode_frame, encode_frame
from workers.ferry.link import ALTITUDE_M, SPEED_MPS, EmpiricalLink, Link, ShannonLink

UNREACHABLE_P = 1e-9
"""Frame success below which a stretch of track is out of reach: the simulation sends nothing there
(the UAV's pings into the void and timers that would fire there wait for the next reachable stretch)."""
UAV_ADDRESS = 0x0013A20040000001
SENSOR_ADDRESS = 0x0013A20040000002


@dataclass
class CollectionResult:
    """What one pass collected; ranges are slant distances (m), times are track times (s)."""

    data_bytes: int
    bytes_delivered: int
    """Bytes of the file the UAV holds after the pass (earlier passes included)."""
    bytes_this_pass: int
    complete: bool
    """The UAV holds the whole file and its CRC32 matched."""
    data_frames_sent: int
    data_frames_delivered: int
    frames_sent: int
    frames_delivered: int
    effective_kbit_s: float
    """Bytes newly delivered this pass × 8 over the time from the first Start_Transfer received to the
    last new chunk received (0 if none)."""
    transfer_start_s: float | None
    transfer_end_s: float | None
    contact_start_s: float | None
    contact_end_s: float | None
    contact_start_range_m: float | None
    """Slant range when the UAV first heard the sensor (usually its first Ack_Ping)."""
    contact_end_range_m: float | None
    """Slant range of the last frame that arrived, either way."""
    closest_range_m: float
    data_log: np.ndarray = field(repr=False)
    """(k, 4): time, slant range, 1/0 delivered and seq of every Send_Data sent this pass."""
    bytes_log: np.ndarray = field(repr=False)
    """(k, 2): time and bytes of the file the UAV holds, at each new chunk's arrival this pass (the
    first row is the start of the pass with the bytes already held)."""
    sender: Sender = field(repr=False)
    receiver: Receiver = field(repr=False)
    clock_end_s: float = 0.0
    """The state machines' clock at the end of the pass (track time, unless a resumed pass's track
    started before the previous one's end: its clock then runs ahead of the track's by a constant)."""

    @property
    def delivery_ratio(self) -> float:
        """Share of the file the UAV holds."""
        return self.bytes_delivered / self.data_bytes if self.data_bytes else 1.0

    @property
    def packet_delivery_ratio(self) -> float:
        """Share of the Send_Data frames sent this pass that arrived."""
        return self.data_frames_delivered / self.data_frames_sent if self.data_frames_sent else 0.0

    def summary(self) -> dict:
        r = lambda v, n=1: None if v is None else round(float(v), n)  # noqa: E731
        return {
            "data_bytes": self.data_bytes, "bytes_delivered": self.bytes_delivered,
            "delivery_ratio": round(self.delivery_ratio, 4), "complete": self.complete,
            "data_frames_sent": self.data_frames_sent, "data_frames_delivered": self.data_frames_delivered,
            "packet_delivery_ratio": round(self.packet_delivery_ratio, 4),
            "frames_sent": self.frames_sent, "frames_delivered": self.frames_delivered,
            "effective_kbit_s": round(self.effective_kbit_s, 2),
            "contact_start_range_m": r(self.contact_start_range_m), "contact_end_range_m": r(self.contact_end_range_m),
            "closest_range_m": r(self.closest_range_m),
            "transfer_s": r(None if self.transfer_start_s is None or self.transfer_end_s is None
                            else self.transfer_end_s - self.transfer_start_s, 2),
        }


def straight_pass(lateral_offset_m: float = 0.0, half_length_m: float = 1500.0, speed_mps: float = SPEED_MPS,
                  dt_s: float = 1.0, sensor_xy=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """A straight, level pass along +x at ``lateral_offset_m`` from the sensor: ``(t (n,), xy (n, 2))``."""
    n = int(math.ceil(2 * half_length_m / (speed_mps * dt_s))) + 1
    t = np.arange(n) * dt_s
    x = -half_length_m + speed_mps * t
    xy = np.column_stack([x + sensor_xy[0], np.full(n, lateral_offset_m + sensor_xy[1])])
    return t, xy


def _file_bytes(data_bytes: int | bytes, seed: int) -> bytes:
    if isinstance(data_bytes, bytes | bytearray):
        return bytes(data_bytes)
    if data_bytes < 0:
        raise ValueError(f"data_bytes {data_bytes} < 0")
    return np.random.default_rng([seed, 0xF11E]).integers(0, 256, int(data_bytes), dtype=np.uint8).tobytes()


def simulate_collection(track_t, track_xy, sensor_xy, data_bytes: int | bytes, link: Link,
                        chunk_bytes: int = 256, seed: int = 0, *, altitude_m: float = ALTITUDE_M,
                        config: ArqConfig | None = None,
                        resume: CollectionResult | None = None) -> CollectionResult:
    """Simulate one sensor's collection by a UAV flying the timed track ``(track_t, track_xy)``.

    track_t: (n,) increasing seconds; track_xy: (n, 2) metres at ``altitude_m`` above the sensor, or
    (n, 3) with heights; sensor_xy: (2,) or (3,). Positions between samples are interpolated linearly.
    data_bytes: the file (bytes) or its size (seeded random content). ``resume``: the result of an
    earlier pass over the same sensor, whose sender and receiver carry on (they are copied, the earlier
    result is left as it was); its file is the one collected and ``data_bytes`` must match its size.
    Track times may start again from zero on a resumed pass: the machines' clock keeps running on.
    The radio channel draws from ``numpy.random.default_rng(seed)``: same inputs, same result.
    """
    t = np.asarray(track_t, dtype=np.float64)
    xy = np.asarray(track_xy, dtype=np.float64)
    if t.ndim != 1 or len(t) < 2 or xy.shape[0] != len(t) or xy.ndim != 2 or xy.shape[1] not in (2, 3):
        raise ValueError("track_t must be (n,) with n >= 2 and track_xy (n, 2) or (n, 3)")
    if np.any(np.diff(t) <= 0):
        raise ValueError("track_t must increase")
    pos = xy if xy.shape[1] == 3 else np.column_stack([xy, np.full(len(t), float(altitude_m))])
    s = np.asarray(sensor_xy, dtype=np.float64)
    s = s if s.shape == (3,) else np.array([s[0], s[1], 0.0])
    ranges = np.linalg.norm(pos - s, axis=1)
    # segments along which no frame can arrive (p < 1e-9 even at their closest point): skipped over
    a, ab = pos[:-1] - s, np.diff(pos, axis=0)
    u = np.clip(-np.einsum("ij,ij->i", a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), tol.tiny), 0.0, 1.0)
    out_of_reach = np.asarray(link.packet_success(np.linalg.norm(a + u[:, None] * ab, axis=1))) < UNREACHABLE_P
    idx = np.arange(len(out_of_reach))
    reachable_from = np.minimum.accumulate(np.where(out_of_reach, len(t), idx)[::-1])[::-1]

    def range_at(tt: float) -> float:
        p = np.array([np.interp(tt, t, pos[:, k]) for k in range(3)])
        return float(np.linalg.norm(p - s))

    if resume is not None:
        sender, receiver = copy.deepcopy(resume.sender), copy.deepcopy(resume.receiver)
        data = sender.files[0].data
        size = len(data_bytes) if isinstance(data_bytes, bytes | bytearray) else int(data_bytes)
        if size != len(data):
            raise ValueError(f"resume: the earlier pass collects a file of {len(data)} bytes, not {size}")
    else:
        cfg = replace(config or ArqConfig(), chunk_bytes=chunk_bytes, tx_status=True)
        data = _file_bytes(data_bytes, seed)
        sender, receiver = Sender(1, cfg), Receiver(cfg)
        sender.offer(data)
    held_before = _held(receiver, sender)
    off = 0.0  # machine clock - track time: the machines' clock never runs backwards over passes
    if resume is not None:
        off = max(0.0, resume.clock_end_s + sender.config.contact_timeout_s - float(t[0]))

    rng = np.random.default_rng(seed)
    queue: deque[tuple[str, Message]] = deque()
    in_flight: tuple[str, Message, float, float] | None = None   # origin, message, start, end
    inbox: dict[str, list[Message]] = {"uav": [], "sensor": []}
    on_air: list[Message] = []   # the sensor's frames that just went out (its radio's Transmit Status)
    frames_sent = frames_delivered = data_sent = data_delivered = 0
    log: list[tuple[float, float, int, int]] = []
    bytes_log: list[tuple[float, int]] = [(float(t[0]), held_before)]
    contact_start = contact_end = transfer_start = transfer_end = None
    contact_start_range = contact_end_range = None
    t_end = float(t[-1])
    now = float(t[0])
    for _ in range(10_000_000):
        for m in receiver.step(now + off, inbox["uav"]):
            queue.append(("uav", m))
        for m in sender.step(now + off, inbox["sensor"], on_air):
            queue.append(("sensor", m))
        inbox = {"uav": [], "sensor": []}
        on_air = []
        if in_flight is None and queue:
            origin, msg = queue.popleft()
            raw = encode_frame(msg)
            in_flight = (origin, msg, now, now + link.frame_time(len(raw)))
            frames_sent += 1
        nxt = min(in_flight[3] if in_flight else math.inf, sender.wakeup() - off, receiver.wakeup() - off)
        if in_flight is None and nxt <= t_end:
            k = min(max(int(np.searchsorted(t, nxt, side="right")) - 1, 0), len(out_of_reach) - 1)
            if out_of_reach[k]:  # nothing can be heard until the next reachable segment
                j = int(reachable_from[k])
                nxt = max(nxt, float(t[j])) if j < len(t) else math.inf
        if nxt > t_end:
            break
        now = max(now, nxt)
        if in_flight is not None and in_flight[3] <= now:
            origin, msg, t0, t1 = in_flight
            in_flight = None
            if origin == "sensor":
                on_air.append(msg)
            d = range_at(0.5 * (t0 + t1))
            ok = bool(rng.random() < float(link.packet_success(d)))
            if isinstance(msg, SendData):
                data_sent += 1
                data_delivered += ok
                log.append((t0, d, int(ok), msg.seq))
            if not ok:
                continue
            frames_delivered += 1
            dest = "sensor" if origin == "uav" else "uav"
            got = _through_radios(msg, origin)
            inbox[dest].append(got)
            contact_end, contact_end_range = t1, d
            if dest == "uav" and contact_start is None:
                contact_start, contact_start_range = t1, d
            if dest == "uav" and isinstance(got, StartTransfer) and transfer_start is None:
                transfer_start = t1
            if dest == "uav" and isinstance(got, SendData) and got.transfer_id in receiver.partial \
                    and not receiver.partial[got.transfer_id].received[got.seq]:
                transfer_end = t1
                bytes_log.append((t1, bytes_log[-1][1] + len(got.chunk)))
    else:  # pragma: no cover - a state machine that never sleeps
        raise RuntimeError("fly-by simulation did not advance")

    f = sender.files[0]
    complete = f.transfer_id in receiver.completed
    if complete and (transfer_end is None or (transfer_start is not None and transfer_end < transfer_start)):
        transfer_end = contact_end
    held = _held(receiver, sender)
    new = held - held_before
    dur = None if transfer_start is None or transfer_end is None else transfer_end - transfer_start
    return CollectionResult(
        data_bytes=len(data), bytes_delivered=held, bytes_this_pass=new, complete=complete,
        data_frames_sent=data_sent, data_frames_delivered=data_delivered,
        frames_sent=frames_sent, frames_delivered=frames_delivered,
        effective_kbit_s=8.0 * new / dur / 1000.0 if dur and new > 0 else 0.0,
        transfer_start_s=transfer_start, transfer_end_s=transfer_end,
        contact_start_s=contact_start, contact_end_s=contact_end,
        contact_start_range_m=contact_start_range, contact_end_range_m=contact_end_range,
        closest_range_m=float(ranges.min()), data_log=np.array(log, dtype=np.float64).reshape(-1, 4),
        bytes_log=np.array(bytes_log, dtype=np.float64).reshape(-1, 2),
        sender=sender, receiver=receiver, clock_end_s=t_end + off,
    )


def collect_along(times_s, distances_m, data_bytes: int | bytes, link: Link | None = None, *,
                  altitude_m: float | None = None, chunk_bytes: int = 256, seed: int = 0,
                  config: ArqConfig | None = None, resume: CollectionResult | None = None) -> CollectionResult:
    """What the UAV collects from one sensor along a sequence of ``(time, distance-to-sensor)`` samples.

    The entry point for a tour: sample the aircraft's distance to the sensor along the tour (any
    spacing; distances between samples are interpolated linearly) and get the bytes delivered
    (``bytes_delivered``, ``complete``, ``bytes_log`` over time). ``distances_m`` are slant distances,
    or horizontal ones if ``altitude_m`` is given (the aircraft's height above the sensor). ``link``
    defaults to :data:`~workers.ferry.link.OPEN_FIELD`. Several visits to one sensor are one call
    over the whole track, or one call per visit chained with ``resume=`` (the file resumes where the
    previous visit left it). Otherwise as :func:`simulate_collection`.
    """
    from workers.ferry.link import OPEN_FIELD

    t = np.asarray(times_s, dtype=np.float64)
    d = np.asarray(distances_m, dtype=np.float64)
    if t.ndim != 1 or d.shape != t.shape:
        raise ValueError("times_s and distances_m must be (n,) arrays of the same length")
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("distances_m must be finite and >= 0")
    slant = d if altitude_m is None else np.hypot(d, float(altitude_m))
    track = np.column_stack([slant, np.zeros_like(slant), np.zeros_like(slant)])
    return simulate_collection(t, track, (0.0, 0.0, 0.0), data_bytes, link or OPEN_FIELD, chunk_bytes, seed,
                               config=config, resume=resume)


def _held(receiver: Receiver, sender: Sender) -> int:
    f = sender.files[0]
    if f.transfer_id in receiver.completed:
        return len(receiver.completed[f.transfer_id])
    inc = receiver.partial.get(f.transfer_id)
    return inc.received_bytes if inc else 0


def _through_radios(msg: Message, origin: str) -> Message:
    """The message as the other host reads it: frame → Transmit Request → air → Receive Packet → frame."""
    src, dst = (UAV_ADDRESS, SENSOR_ADDRESS) if origin == "uav" else (SENSOR_ADDRESS, UAV_ADDRESS)
    tx = xbee.decode(xbee.encode(xbee.TransmitRequest(1, dst, encode_frame(msg)), escaped=True), escaped=True)
    assert isinstance(tx, xbee.TransmitRequest)
    rx = xbee.decode(xbee.encode(xbee.ReceivePacket(src, tx.data), escaped=True), escaped=True)
    assert isinstance(rx, xbee.ReceivePacket)
    return decode_frame(rx.data)


def pass_kbit_s(link: Link, size: int = 20 * 1024, *, seeds: int = 8, lateral_offset_m: float = 0.0) -> float:
    """Mean effective rate (kbit/s) of ``size`` bytes collected on straight passes (seeds 0..seeds-1)."""
    t, xy = straight_pass(lateral_offset_m)
    return float(np.mean([simulate_collection(t, xy, (0.0, 0.0), size, link, seed=s).effective_kbit_s
                          for s in range(seeds)]))


def calibrate_rate_on_pass(link: EmpiricalLink | ShannonLink, target_kbit_s: float = 15.0, size: int = 20 * 1024, *,
                           seeds: int = 8, iters: int = 16) -> float:
    """The link rate (bit/s) at which overhead passes over ``link`` collect ``size`` bytes at
    ``target_kbit_s`` on average (seeds 0..seeds-1, the same draws for every rate tried): Table 4.4's
    15 kbit/s for the 20 kB file in the open field, edge losses and retransmissions included."""
    lo, hi = 5_000.0, 200_000.0
    for _ in range(iters):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if pass_kbit_s(replace(link, rate_bps=mid), size, seeds=seeds) < target_kbit_s else (lo, mid)
    return math.sqrt(lo * hi)


def forest_shortfall(open_link: Link, forest_link: Link, *, seeds: int = 10, size: int = 20 * 1024) -> float:
    """1 − (forest's share of Send_Data frames delivered) / (open field's), overhead passes, mean of seeds."""
    t, xy = straight_pass(0.0)
    pdr = [np.mean([simulate_collection(t, xy, (0.0, 0.0), size, lk, seed=s).packet_delivery_ratio
                    for s in range(seeds)]) for lk in (open_link, forest_link)]
    return float(1.0 - pdr[1] / pdr[0])


def fit_shape(kind: str = "empirical", grid=None, *, seeds: int = 10,
              target: float = 0.25) -> tuple[float, list[tuple[float, float]]]:
    """The shape parameter (``slope`` of :class:`EmpiricalLink`, ``shadowing_db`` of
    :class:`ShannonLink`) whose fitted open-field and forest links give the forest ``target`` fewer
    packets delivered (the middle of the stated 20–30 %), over a coarse grid.

    Returns the best grid value and every ``(value, shortfall)`` tried.
    """
    from workers.ferry.link import LATENCY_S, RATE_BPS, TARGETS, fit_empirical, fit_shannon

    if kind not in ("empirical", "shannon"):
        raise ValueError(f"kind must be 'empirical' or 'shannon', not {kind!r}")
    grid = grid or ((8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0) if kind == "empirical" else (1.0, 1.25, 1.5, 2.0, 3.0, 4.0))
    fit = fit_empirical if kind == "empirical" else fit_shannon
    key = "slope" if kind == "empirical" else "shadowing_db"
    tried = []
    for v in grid:
        o, f = (fit(terrain, TARGETS[terrain]["range_m"], TARGETS[terrain]["delivered"], rate_bps=RATE_BPS,
                    latency_s=LATENCY_S, **{key: v}) for terrain in ("open", "forest"))
        tried.append((float(v), forest_shortfall(o, f, seeds=seeds)))
    best = min(tried, key=lambda p: abs(p[1] - target))[0]
    return best, tried
