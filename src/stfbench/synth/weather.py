"""Fog, rain and snow for target scans, re-implemented from the published equations.

All models act on a measured :class:`~stfbench.synth.raycast.Sweep` (points in the sensor frame with
intensity in [0, 1]) and share one detection rule with the sensors (LISA, Kilic et al. 2021): a return
of power ``P`` is seen when ``P >= P_MIN``. A clear-weather return has signal-to-noise ratio
``snr = max(i / R^2, P_MIN) / P_MIN >= 1`` (it was detected); weather multiplies its power by the
two-way transmission ``exp(-2 alpha R)`` and by the share of the beam no particle blocks, and the point
is **lost** when ``snr`` drops below 1. Points that weather moves or creates (fog clutter, rain drops,
snow flakes) are flagged ``noise``; the SemanticSTF writer labels them 20, *invalid*, which training
and evaluation ignore. Severity 0 leaves a sweep unchanged.

Fog (Hahner et al., ICCV 2021; ``shared/reference/weather.md`` 1.1-1.5)
    Hard target: ``i_hard = i exp(-2 alpha R0)``. Soft target: the fog backscatter integral
    ``I(R0) = max_R int_0^{2 tau_H} sin^2(pi t / 2 tau_H) exp(-2 alpha r) xi(r) / r^2 H(R0 - r) dt`` with
    ``r = R - c t / 2``, ``tau_H = 20 ns`` and the linear overlap ``xi`` (0 below 0.9 m, 1 above 1 m),
    computed here by one banded cumulative sum (:func:`fog_integral`). The fog return wins when
    ``I(R0) R0^2 beta / beta0 > exp(-2 alpha R0)`` (``beta0 = 1e-6 / pi``): independent of the
    intensity, so every point beyond a critical range becomes clutter at the argmax range (about
    4.6-4.7 m) plus ``noise * Beta(2, 20)`` (Hahner's variant v4, noise 10 m), with intensity
    ``i I R0^2 beta / beta0`` clipped to 1. ``beta = 0.046 / MOR`` and ``MOR = ln(20) / alpha``
    (Koschmieder). Fog clutter needs a target behind it, so empty beams stay empty (as in Hahner's model).

Rain (LISA, Marshall-Palmer; weather.md 2.2-2.3)
    Drops of diameter ``D`` (mm) with ``N(D) = 8000 exp(-Lambda D)`` per m^3 and mm,
    ``Lambda = 4.1 R^-0.21``; extinction ``alpha = 1e-6 pi N0 / Lambda^3`` (Q_ext = 2). A drop at range
    ``r`` in a beam of divergence 3 mrad blocks ``f = min((D / (theta r))^2, 1)`` of the beam and
    returns ``P = rho_F f / r^2`` with the water Fresnel reflectance ``rho_F = 0.020``. Only drops whose
    return can reach ``P_MIN`` matter: they lie closer than ``r_vis(D) = (rho_F D^2 / (theta^2 P_MIN))^(1/4)``,
    so we sample exactly those: their count per beam is Poisson with mean
    ``(pi / 12) theta^2 c^3 N0 Gamma(2.5) / Lambda^2.5`` (``r_vis = c sqrt(D)``), their diameters
    ``Gamma(2.5, 1 / Lambda)`` and their ranges uniform in the cone volume up to ``r_vis``. The strongest
    return wins: a drop moves the point to the drop (clutter); otherwise the target is kept with
    power ``P0 (1 - sum f) exp(-2 alpha R)``, range noise ``N(0, dR / sqrt(2 P0 / P_MIN))``, dR = 9 cm,
    and lost below ``P_MIN``. Empty beams can return drops. Then wet ground (below).

Snow (Hahner et al., CVPR 2022, with Gunn-Marshall sizes; weather.md 2.1-2.2)
    As rain, with ``N0 = 7600 R^-0.87``, ``Lambda = 2.55 R^-0.48`` (R: water-equivalent rate, mm/h) and
    the flake reflectivity 0.9 of Hahner's model: flakes occlude, scatter and add clutter up to ~15 m.

Wet ground (Bijelic's water-film model, as used by Hahner and Robo3D; weather.md 2.1d)
    Road, parking, sidewalk and other-ground returns see a water film of ``water`` mm: Fresnel
    transmission air -> water -> ground -> water -> air, ``T = t_a rho t_w / (1 - rho r_w)`` per
    polarisation, ``t = max(T_s, T_p)`` at the flat-earth incidence ``theta = arccos(-z / R)``, mixed as
    ``(1 - f) rho + f t`` with ``f = min(water / 1.2 mm, 1)`` (the released code also divides the film
    term by theta in radians, a unit slip we do not copy). Intensity never increases; ground returns
    whose power falls below ``P_MIN`` drop out.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from .. import portable as pm
from ..errors import StfbenchError
from ..registry import Registry
from .raycast import Sweep
from .scene import LANE_MARKING, OTHER_GROUND, PARKING, ROAD, SIDEWALK
from .sensors import P_MIN

C_LIGHT = 299_792_458.0
TAU_H = 20e-9  # s, half-power pulse width (Hahner fog)
BETA0 = 1e-6 / np.pi  # differential reflectivity of the hard target model
R1, R2 = 0.9, 1.0  # m, overlap function ramp
DIVERGENCE = 3e-3  # rad, beam divergence (LISA, Hahner snow)
RANGE_ACCURACY = 0.09  # m, LISA dR
MIN_PARTICLE_RANGE = 1.0  # m: closer particles sit inside the sensor housing's blind zone
GAMMA_2_5 = 0.75 * np.sqrt(np.pi)  # Gamma(2.5) = 3 sqrt(pi) / 4, from IEEE operations (math.gamma calls the C library)
GROUND = np.array([ROAD, PARKING, SIDEWALK, OTHER_GROUND, LANE_MARKING])
N_WATER = 1.33


@dataclass
class WeatherResult:
    """A sweep after weather, which of its points weather made (``noise``) and what happened."""

    sweep: Sweep
    noise: np.ndarray  # bool per point: moved or created by weather (SemanticSTF label 20)
    dropped: int = 0  # returns that vanished below the detection threshold
    replaced: int = 0  # returns outshone by a weather return (fog clutter, a drop, a flake) in their beam
    created: int = 0  # weather returns in beams that returned nothing in clear weather

    @property
    def lost(self) -> int:
        """Clear-weather returns that are no longer measured: dropped or replaced."""
        return self.dropped + self.replaced

    @property
    def clutter(self) -> int:
        """Points that weather put where no surface is: replaced and created returns."""
        return self.replaced + self.created


def _ranges(points: np.ndarray) -> np.ndarray:
    xyz = points[:, :3]
    return pm.norm3(xyz)


def _snr(points: np.ndarray, r: np.ndarray) -> np.ndarray:
    return np.maximum(points[:, 3] / np.maximum(r, 1e-3) ** 2, P_MIN) / P_MIN


def _unchanged(sweep: Sweep) -> WeatherResult:
    return WeatherResult(sweep, np.zeros(len(sweep.points), bool))


# --- fog ----------------------------------------------------------------------------------------------


def fog_integral(alpha: float, r_max: float = 15.0, dr: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(R0 grid, I(R0) in s/m^2, argmax range R_fog(R0))`` of the soft-target fog integral.

    With ``r_l`` the slice ranges on a ``dr`` grid and ``s_k = sin^2(pi k dr / (c tau_H))`` the pulse
    shape ``k`` slices behind the receiving range, ``g[k, j] = sum_{l <= j} s_{k-l} e_l dt`` where
    ``e = exp(-2 alpha r) xi(r) / r^2`` and ``dt = 2 dr / c``; ``I(r_j) = max_{k <= j} g[k, j]``: the fog
    peak must come before the target's. The plateau agrees with Hahner's tables to 0.1 % (3.816e-9
    s/m^2 for alpha = 0.06) and so do the critical ranges; below 4 m, where fog never wins, the values
    differ by up to 25 % (4.2e-10 against 3.3e-10 at 2 m). The maximum is reached near 4.6-4.7 m, so
    beyond ``r_max`` the integral is at its plateau.
    """
    r = np.arange(1, int(r_max / dr) + 1) * dr
    e = np.where(r >= R1, pm.exp(-2 * alpha * r) * np.clip((r - R1) / (R2 - R1), 0, 1) / r**2, 0.0)
    m = int(round(C_LIGHT * TAU_H / dr))  # the pulse spans c tau_H of range
    lag = np.arange(len(r))[:, None] - np.arange(len(r))[None, :]  # k - l
    band = (lag >= 0) & (lag <= m)
    g = np.where(band, pm.sin(np.pi * np.clip(lag, 0, m) * dr / (C_LIGHT * TAU_H)) ** 2, 0.0) * e[None, :]
    g = np.cumsum(g, axis=1) * (2 * dr / C_LIGHT)
    g = np.where(lag <= 0, g, 0.0)  # receiving range k at most the target range j (lag = k - j here)
    return r, g.max(axis=0), r[g.argmax(axis=0)]


def fog_beta(alpha: float) -> float:
    """Hahner's backscattering coefficient ``beta = 0.046 / MOR`` with ``MOR = ln(20) / alpha``."""
    return 0.046 * alpha / pm.log(20.0)


def fog_critical_range(alpha: float, beta: float | None = None) -> float:
    """The smallest range at which fog clutter outshines a hard target (``inf`` if none below 200 m)."""
    beta = fog_beta(alpha) if beta is None else beta
    grid, integral, _ = fog_integral(alpha)
    r0 = np.arange(0.1, 200.0, 0.1)
    wins = np.interp(r0, grid, integral) * r0**2 * beta / BETA0 > pm.exp(-2 * alpha * r0)
    return float(r0[np.argmax(wins)]) if wins.any() else float("inf")


def fog(sweep: Sweep, alpha: float, rng: np.random.Generator, beta: float | None = None, noise: float = 10.0):
    """Hahner fog with extinction ``alpha`` (1/m); ``beta`` defaults to ``0.046 / MOR``."""
    if alpha == 0 and not beta:
        return _unchanged(sweep)
    beta = fog_beta(alpha) if beta is None else beta
    p = sweep.points.copy()
    r = _ranges(p)
    grid, integral, argmax = fog_integral(alpha)
    i_ratio = np.interp(r, grid, integral) * r**2 * beta / BETA0
    transmission = pm.exp(-2 * alpha * r)
    clutter = i_ratio > transmission
    new_r = np.interp(r[clutter], grid, argmax) + noise * rng.beta(2.0, 20.0, int(clutter.sum()))
    p[clutter, :3] *= (new_r / np.maximum(r[clutter], 1e-6))[:, None]
    p[clutter, 3] = np.minimum(p[clutter, 3] * i_ratio[clutter], 1.0)
    kept = ~clutter
    snr = _snr(sweep.points, r)
    lost = kept & (snr * transmission < 1.0)
    p[kept, 3] *= transmission[kept]
    keep = ~lost
    return WeatherResult(_subset(sweep, p, keep), clutter[keep], int(lost.sum()), int(clutter.sum()))


def _subset(sweep: Sweep, points: np.ndarray, keep: np.ndarray) -> Sweep:
    points = points[keep].astype(np.float32, copy=False)
    return replace(sweep, points=points, raw=sweep.raw[keep], ring=sweep.ring[keep], instance=sweep.instance[keep])


# --- rain and snow --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Particles:
    """An exponential size distribution ``N(D) = n0 exp(-lam D)`` (m^-3 mm^-1) of reflectivity ``rho``."""

    n0: float
    lam: float  # 1/mm
    rho: float

    @property
    def extinction(self) -> float:
        """``alpha = 1e-6 (pi / 4) int D^2 Q_ext N(D) dD`` with Q_ext = 2, in 1/m."""
        return 1e-6 * np.pi * self.n0 / (self.lam * self.lam * self.lam)

    @property
    def visible_scale(self) -> float:
        """``c`` in ``r_vis(D) = c sqrt(D_mm)``: beyond it a particle's return is below ``P_MIN``."""
        return pm.power(self.rho * 1e-6 / (DIVERGENCE**2 * P_MIN), 0.25)

    @property
    def visible_per_beam(self) -> float:
        """Mean number of particles per beam whose return reaches ``P_MIN``."""
        c = self.visible_scale
        return np.pi / 12 * DIVERGENCE**2 * (c * c * c) * self.n0 * GAMMA_2_5 / pm.power(self.lam, 2.5)


def marshall_palmer(rate: float) -> Particles:
    return Particles(8000.0, 4.1 * pm.power(rate, -0.21), 0.020)


def gunn_marshall(rate: float) -> Particles:
    return Particles(7600.0 * pm.power(rate, -0.87), 2.55 * pm.power(rate, -0.48), 0.9)


def _precipitation(
    sweep: Sweep, particles: Particles | None, water_mm: float, rng: np.random.Generator
) -> WeatherResult:
    """Rain or snow (``particles``, or none) over a ground water film of ``water_mm``, in one pass."""
    p = sweep.points.copy()
    n, m = len(p), len(sweep.sky)
    r = _ranges(p)
    snr = _snr(p, r)
    if water_mm > 0:
        ratio = _wet_ratio(p, r, sweep.raw, water_mm)
        p[:, 3] *= ratio
        snr *= ratio
    alpha = particles.extinction if particles else 0.0
    transmission = pm.exp(-2 * alpha * r)
    target = np.concatenate([snr * P_MIN * transmission, np.zeros(m)])  # extinction covers mean blocking
    scatter = np.zeros(n + m, bool)
    best = np.zeros(n + m)
    best_range = np.zeros(n + m)
    if particles:
        # only particles that outshine the target matter: P = rho D^2 / (theta^2 r^4) > max(P0, P_MIN)
        # holds inside r_win(D) = r_vis(D) (P_MIN / P0)^(1/4); their number is Poisson with the visible
        # mean thinned by the volume ratio, drawn as one Poisson total spread over the beams
        ratio = np.minimum(1.0, P_MIN / np.maximum(target, 1e-30))
        cum = np.cumsum(pm.power(ratio, 0.75)) * particles.visible_per_beam
        total = rng.poisson(cum[-1])
        beam = np.searchsorted(cum, np.sort(rng.random(total)) * cum[-1], side="right")
        d = rng.gamma(2.5, 1.0 / particles.lam, total)  # mm, tilted by r_win^3 ~ D^1.5
        shrink = np.sqrt(np.sqrt(ratio[beam]))
        rp = np.maximum(particles.visible_scale * shrink * np.sqrt(d) * pm.power(rng.random(total), 1 / 3), 1e-6)
        reach = np.concatenate([r, np.full(m, np.inf)])
        frac = np.minimum((d * 1e-3 / (DIVERGENCE * rp)) ** 2, 1.0)
        power = particles.rho * frac / rp**2 * pm.exp(-2 * alpha * rp)
        wins = (rp > MIN_PARTICLE_RANGE) & (rp < reach[beam]) & (power > target[beam]) & (power >= P_MIN)
        beam, rp, power = beam[wins], rp[wins], power[wins]
        np.maximum.at(best, beam, power)
        strongest = power >= best[beam]
        best_range[beam[strongest]] = rp[strongest]
        scatter = best > 0
    lost = ~scatter[:n] & (target[:n] < P_MIN)

    kept = ~scatter[:n] & ~lost
    if particles:  # range noise N(0, dR / sqrt(2 SNR)) and attenuation on the returns that stay
        sigma = RANGE_ACCURACY / np.sqrt(2 * np.maximum(target[:n], P_MIN) / P_MIN)
        noise = rng.standard_normal(n, dtype=np.float32) * sigma / np.maximum(r, 1e-6)
        p[:, :3] *= np.where(kept, 1.0 + noise, 1.0).astype(np.float32)[:, None]
        p[:, 3] *= np.where(kept, transmission, 1.0).astype(np.float32)
    moved = np.flatnonzero(scatter[:n])
    p[moved, :3] *= (best_range[moved] / np.maximum(r[moved], 1e-6))[:, None]
    p[moved, 3] = np.minimum(best[moved] * best_range[moved] ** 2, 1.0)
    keep = ~lost
    result = _subset(sweep, p, keep)
    noise = scatter[:n][keep]
    sky_hits = np.flatnonzero(scatter[n:])  # drops and flakes in empty beams become new points
    if sky_hits.size:
        reach = best_range[n + sky_hits]
        new = np.empty((sky_hits.size, 4), np.float32)
        new[:, :3] = sweep.sky[sky_hits] * reach[:, None]
        new[:, 3] = np.minimum(best[n + sky_hits] * reach**2, 1.0)
        empty = np.ones(m, bool)
        empty[sky_hits] = False
        result = replace(
            result,
            points=np.concatenate([result.points, new]),
            raw=np.concatenate([result.raw, np.zeros(sky_hits.size, result.raw.dtype)]),
            ring=np.concatenate([result.ring, sweep.sky_ring[sky_hits]]),
            instance=np.concatenate([result.instance, np.zeros(sky_hits.size, result.instance.dtype)]),
            sky=sweep.sky[empty],
            sky_ring=sweep.sky_ring[empty],
        )
        noise = np.concatenate([noise, np.ones(sky_hits.size, bool)])
    return WeatherResult(result, noise, int(lost.sum()), int(scatter[:n].sum()), int(sky_hits.size))


def _fresnel(cos_i: np.ndarray, n1: float, n2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Power reflectances ``(R_s, R_p)`` from medium n1 into n2, and the refracted angle's cosine."""
    sin_t = n1 / n2 * np.sqrt(np.clip(1 - cos_i**2, 0, 1))
    cos_t = np.sqrt(np.clip(1 - sin_t**2, 0, 1))
    rs = ((n1 * cos_i - n2 * cos_t) / (n1 * cos_i + n2 * cos_t)) ** 2
    rp = ((n1 * cos_t - n2 * cos_i) / (n1 * cos_t + n2 * cos_i)) ** 2
    return rs, rp, cos_t


def _wet_ratio(p: np.ndarray, r: np.ndarray, raw: np.ndarray, water_mm: float) -> np.ndarray:
    """The factor (<= 1) by which a water film of ``water_mm`` scales each return's power."""
    ratio = np.ones(len(p), np.float32)
    ground = np.flatnonzero(np.isin(raw, GROUND))
    cos = np.clip(-p[ground, 2] / np.maximum(r[ground], 1e-6), 1e-3, 1.0)
    rho = np.clip(p[ground, 3], 0.05, 1.0)
    air_s, air_p, cos_w = _fresnel(cos, 1.0003, N_WATER)
    water_s, water_p, _ = _fresnel(cos_w, N_WATER, 1.0003)
    t_s = (1 - air_s) * rho * (1 - water_s) / (1 - rho * water_s)
    t_p = (1 - air_p) * rho * (1 - water_p) / (1 - rho * water_p)
    f = min(water_mm / 1.2, 1.0)
    ratio[ground] = np.clip(((1 - f) * rho + f * np.maximum(t_s, t_p)) / rho, 0.0, 1.0)
    return ratio


def wet_ground(sweep: Sweep, water_mm: float) -> WeatherResult:
    """A water film of ``water_mm`` on road, parking, sidewalk and other-ground, and nothing else."""
    return _precipitation(sweep, None, water_mm, np.random.default_rng(0)) if water_mm > 0 else _unchanged(sweep)


def rain(sweep: Sweep, rate: float, rng: np.random.Generator, water_mm: float | None = None) -> WeatherResult:
    """Rain of ``rate`` mm/h; the ground's water film defaults to ``0.2 + rate / 50`` mm (at most 1.2)."""
    water = (min(0.2 + rate / 50, 1.2) if rate > 0 else 0.0) if water_mm is None else water_mm
    if rate == 0 and water == 0:
        return _unchanged(sweep)
    return _precipitation(sweep, marshall_palmer(rate) if rate > 0 else None, water, rng)


def snow(sweep: Sweep, rate: float, rng: np.random.Generator, water_mm: float | None = None) -> WeatherResult:
    """Snow of water-equivalent ``rate`` mm/h; slush on the ground defaults to ``0.1 rate`` mm."""
    water = 0.1 * rate if water_mm is None else water_mm
    if rate == 0 and water == 0:
        return _unchanged(sweep)
    return _precipitation(sweep, gunn_marshall(rate) if rate > 0 else None, water, rng)


@dataclass(frozen=True)
class WeatherSpec:
    """A SemanticSTF weather: the model, its severity parameter and the range per-scan draws come from."""

    name: str
    model: Callable[..., WeatherResult]
    parameter: str
    low: float
    high: float
    source: str

    def check(self, severity: float) -> float:
        if not np.isfinite(severity) or severity < 0 or severity > 10 * self.high:
            raise StfbenchError(
                f"{self.name} severity {severity} ({self.parameter}) must lie in 0..{10 * self.high:g};"
                f" the documented range is {self.low:g}..{self.high:g}"
            )
        return float(severity)

    def draw(self, rng: np.random.Generator) -> float:
        return float(rng.uniform(self.low, self.high))

    def __call__(self, sweep: Sweep, severity: float, rng: np.random.Generator) -> WeatherResult:
        return self.model(sweep, self.check(severity), rng)


WEATHER_MODELS: Registry[WeatherSpec] = Registry.of(
    "weather",
    (
        WeatherSpec("dense_fog", fog, "alpha, 1/m", 0.03, 0.1, "MOR 30-100 m (weather.md 5.3)"),
        WeatherSpec("light_fog", fog, "alpha, 1/m", 0.005, 0.02, "MOR 150-600 m (weather.md 5.3)"),
        WeatherSpec("rain", rain, "rate, mm/h", 5.0, 50.0, "LISA-style rain 5-50 mm/h (weather.md 2.3)"),
        WeatherSpec("snow", snow, "water-equivalent rate, mm/h", 0.5, 2.5, "Hahner's light to heavy (weather.md 2.3)"),
    ),
)


get_weather = WEATHER_MODELS.get
