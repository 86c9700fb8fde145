"""GPS in an urban canyon, and an IMU-like dead-reckoning prior that drifts.

**GPS** (:class:`GpsReceiver`). A fixed constellation of satellites (azimuth, elevation above the
``mask_deg`` elevation mask, seeded) is traced from the receiver on the scene's mesh:

- a satellite whose line of sight is clear gives a pseudorange with noise: a Gauss–Markov error per
  satellite (``correlated_sigma_m``, time constant ``tau_s``: atmosphere, orbit, clock) plus white
  noise (``white_sigma_m``);
- a satellite behind a building is received by reflection (multipath, non-line-of-sight) with
  probability ``nlos_p``, when a facade behind the receiver (a horizontal ray opposite the
  satellite's azimuth, within ``reflect_range_m``) can reflect it; its pseudorange is then too long
  by the extra path of a mirror reflection, 2·d·cos(elevation)·cos(α), d the facade's distance along
  its normal and α the angle between that normal and the satellite's azimuth;
- with fewer than ``min_satellites`` satellites, or a horizontal dilution of precision above
  ``max_hdop``, there is no fix (a dropout, as a receiver's quality mask gives); otherwise the fix is the least-squares
  position and clock from the pseudoranges (so the error grows with the geometry's dilution of
  precision as the sky closes in, and the multipath biases it sideways, often into a facade). Like a
  receiver's fault detection and exclusion, the satellite of largest residual is dropped while the
  residuals are larger than the noise explains and more than ``min_satellites`` remain; a
  reflection whose excess path is shared by the others' geometry stays undetected.

The share of the sky hidden at the receiver (:func:`sky_occlusion`, rays cast upwards) is reported
with each fix.

**Dead reckoning** (:class:`Odometry`). The increments of a flight between two poses, in the frame of
the first pose's heading, are measured with a scale-factor error (drawn per run), a velocity bias
that random-walks, white noise, and a heading increment with a gyro bias; roll and pitch are measured
with small white noise (gravity).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workers.localize.pose import rot_z, wrap


def sky_occlusion(raycaster, position: np.ndarray, rays: int = 128, mask_deg: float = 10.0, seed: int = 0) -> float:
    """Share of the sky above the elevation mask hidden by geometry at ``position`` (rays spread over
    the sky's solid angle, the same directions for every call with the same ``rays`` and ``seed``)."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(math.sin(math.radians(mask_deg)), 1.0, rays)
    az = rng.uniform(0, 2 * math.pi, rays)
    r = np.sqrt(1 - z**2)
    dirs = np.stack([r * np.cos(az), r * np.sin(az), z], axis=1)
    t, _ = raycaster.cast(np.asarray(position, float)[None], dirs)
    return float(np.isfinite(t).mean())


@dataclass(frozen=True)
class GpsParams:
    satellites: int = 10
    mask_deg: float = 10.0
    white_sigma_m: float = 0.4
    correlated_sigma_m: float = 1.2
    tau_s: float = 60.0
    nlos_p: float = 0.5
    reflect_range_m: float = 40.0
    min_satellites: int = 5
    max_hdop: float = 5.0
    raim_k: float = 3.0


@dataclass(frozen=True)
class GpsFix:
    """position (3,) or None (no fix); satellites: line of sight / reflected / lost; hdop; the sky
    occlusion at the receiver."""

    position: np.ndarray | None
    los: int
    nlos: int
    lost: int
    hdop: float
    sky_occluded: float


class GpsReceiver:
    """A receiver with its own constellation and error processes (seeded)."""

    def __init__(self, raycaster, params: GpsParams = GpsParams(), seed: int = 0):
        self.rc = raycaster
        self.p = params
        self.rng = np.random.default_rng(seed)
        n = params.satellites
        # elevations spread over the sky's solid angle above the mask, azimuths uniform
        el = np.arcsin(self.rng.uniform(math.sin(math.radians(params.mask_deg)), 0.98, n))
        az = self.rng.uniform(0, 2 * math.pi, n)
        self.elev = el
        self.u = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
        self.err = self.rng.normal(0, params.correlated_sigma_m, n)
        self.t: float | None = None

    def fix(self, position: np.ndarray, time_s: float) -> GpsFix:
        p = self.p
        pos = np.asarray(position, float)
        if self.t is not None:
            a = math.exp(-max(time_s - self.t, 0.0) / p.tau_s)
            self.err = a * self.err + math.sqrt(1 - a * a) * self.rng.normal(0, p.correlated_sigma_m, len(self.err))
        self.t = time_s
        t_hit, _ = self.rc.cast(pos[None], self.u)
        los = ~np.isfinite(t_hit)
        back = -self.u[:, :2] / np.linalg.norm(self.u[:, :2], axis=1, keepdims=True)
        back3 = np.column_stack([back, np.zeros(len(back))])
        t_back, n_back = self.rc.cast(pos[None], back3)
        cos_rel = np.abs((n_back * back3).sum(axis=1))  # the facade's normal against the reflected path
        can_reflect = np.isfinite(t_back) & (t_back <= p.reflect_range_m)
        nlos = ~los & can_reflect & (self.rng.random(len(los)) < p.nlos_p)
        used = los | nlos
        occ = sky_occlusion(self.rc, pos, mask_deg=p.mask_deg)
        if used.sum() < p.min_satellites:
            return GpsFix(None, int(los.sum()), int(nlos.sum()), int((~used).sum()), math.inf, occ)
        rho = self.err + self.rng.normal(0, p.white_sigma_m, len(self.err))
        excess = 2.0 * np.nan_to_num(t_back, posinf=0.0) * cos_rel**2 * np.cos(self.elev)
        rho = rho + np.where(nlos, excess, 0.0)
        idx = np.flatnonzero(used)
        while True:  # fault detection and exclusion: drop the worst satellite while the residuals say a fault
            g = np.column_stack([-self.u[idx], np.ones(len(idx))])
            sol, *_ = np.linalg.lstsq(g, rho[idx], rcond=None)
            res = rho[idx] - g @ sol
            dof = len(idx) - 4
            if dof < 1 or float(res @ res) / dof <= (p.raim_k * p.white_sigma_m) ** 2 + p.correlated_sigma_m**2:
                break
            if len(idx) <= p.min_satellites:
                break
            idx = np.delete(idx, int(np.argmax(np.abs(res))))
        cov = np.linalg.inv(g.T @ g)
        hdop = math.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))
        if hdop > p.max_hdop:
            return GpsFix(None, int(los.sum()), int(nlos.sum()), int((~used).sum()), hdop, occ)
        return GpsFix(pos + sol[:3], int(los.sum()), int(nlos.sum()), int((~used).sum()), hdop, occ)


@dataclass(frozen=True)
class OdometryParams:
    """scale_sigma: per-run scale-factor error (fraction); velocity_noise: white noise (m/s/√Hz);
    velocity_bias_walk: random walk of the velocity bias (m/s/√s); gyro_bias_dps: per-run heading-rate
    bias (°/s, drawn with this σ); gyro_noise: heading white noise (rad/√s); tilt_sigma_deg: roll and
    pitch noise; bias_allowance_mps: the velocity error per step a filter should allow for (not part of
    the simulation)."""

    scale_sigma: float = 0.02
    velocity_noise: float = 0.05
    velocity_bias_walk: float = 0.01
    gyro_bias_dps: float = 0.01
    gyro_noise: float = 0.001
    tilt_sigma_deg: float = 0.2
    bias_allowance_mps: float = 0.2


class Odometry:
    """Measured increments between true poses (seeded; see the module docstring)."""

    def __init__(self, params: OdometryParams = OdometryParams(), seed: int = 0):
        self.p = params
        self.rng = np.random.default_rng(seed)
        self.scale = self.rng.normal(0, params.scale_sigma)
        self.gyro_bias = math.radians(self.rng.normal(0, params.gyro_bias_dps))
        self.v_bias = np.zeros(3)

    def step(self, p0: np.ndarray, yaw0: float, p1: np.ndarray, yaw1: float, dt: float) -> tuple[np.ndarray, float]:
        """(Δp in the frame of heading yaw0, Δyaw) measured for the true move (p0, yaw0) → (p1, yaw1)."""
        pr = self.p
        self.v_bias = self.v_bias + self.rng.normal(0, pr.velocity_bias_walk * math.sqrt(dt), 3)
        dp = rot_z(yaw0).T @ (np.asarray(p1, float) - np.asarray(p0, float))
        dp_m = (1 + self.scale) * dp + self.v_bias * dt + self.rng.normal(0, pr.velocity_noise * math.sqrt(dt), 3)
        dyaw = wrap(yaw1 - yaw0) + self.gyro_bias * dt + self.rng.normal(0, pr.gyro_noise * math.sqrt(dt))
        return dp_m, dyaw

    def tilt(self, roll: float, pitch: float) -> tuple[float, float]:
        s = math.radians(self.p.tilt_sigma_deg)
        return roll + self.rng.normal(0, s), pitch + self.rng.normal(0, s)

    def process_noise(self, dp: np.ndarray, dt: float) -> tuple[np.ndarray, float]:
        """(σ² of Δp per axis, σ² of Δyaw) a filter should assume for one increment (the scale
        error is the filter's state, see workers/localize/fusion.py; 0.2 % of the step stands for
        what the scale state leaves; ``bias_allowance_mps`` stands for the velocity bias, which a
        white-noise model cannot follow as it random-walks)."""
        pr = self.p
        dist = float(np.linalg.norm(dp))
        var_p = pr.velocity_noise**2 * dt + (pr.bias_allowance_mps * dt) ** 2 + (0.002 * dist) ** 2 + 1e-4
        var_yaw = (math.radians(pr.gyro_bias_dps) * dt) ** 2 + pr.gyro_noise**2 * dt + 1e-8
        return np.full(3, var_p), var_yaw
