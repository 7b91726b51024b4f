"""ESIM-style event model on log intensity, vectorised over pixels.

Each pixel keeps a reference log intensity; between two rendered frames the log
intensity is linearly interpolated, and every crossing of reference +/- C emits
one event at the interpolated crossing time (several per pixel per step when the
change is large).  Per-pixel thresholds carry Gaussian mismatch.  A refractory
period drops events closer than ``refractory_ns`` to the pixel's previous event
(the reference still advances: the pixel is held in reset, the change is lost).
Timestamps are on a 1 us grid by default, like a DAVIS.
Leak drifts the reference down so static pixels fire rare ON events; shot noise
adds independent events of random polarity (rates in Hz per pixel).

DAVIS-like defects beyond that, all off by default: hot pixels (a fixed random
set of pixels firing at ``hot_pixel_hz`` whatever the scene does), a per-pixel
spread of the refractory period (log-normal, ``refractory_spread`` its sigma) and
a slow global drift of both thresholds (bias/temperature drift:
``C(t) = C (1 + threshold_drift sin(2 pi t / drift_period_s + phase))``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from e2depth_ros.errors import ConfigError

__all__ = ["EventModelConfig", "EventSimulator", "log_intensity"]


def log_intensity(img: np.ndarray, eps: float) -> np.ndarray:
    """log(I + eps) of linear irradiance I in [0, 1]; eps sets the dark-light contrast compression."""
    return np.log(img.astype(np.float64) + eps)


@dataclass(frozen=True, slots=True)
class EventModelConfig:
    """Contrast thresholds (log units), mismatch, refractory (ns), noise rates (Hz/px), log epsilon."""

    c_pos: float = 0.2
    c_neg: float = 0.2
    sigma: float = 0.03
    refractory_ns: int = 0
    shot_noise_hz: float = 0.0
    leak_hz: float = 0.0
    log_eps: float = 1e-3
    resolution_ns: int = 1000
    hot_pixel_fraction: float = 0.0
    hot_pixel_hz: float = 0.0
    refractory_spread: float = 0.0
    threshold_drift: float = 0.0
    drift_period_s: float = 5.0

    def __post_init__(self) -> None:
        for name in ("c_pos", "c_neg"):
            if not 0.01 <= getattr(self, name) <= 2.0:
                msg = f"{name} must be within [0.01, 2.0] log units, got {getattr(self, name)}"
                raise ConfigError(msg)
        for name in ("sigma", "refractory_ns", "shot_noise_hz", "leak_hz", "hot_pixel_hz", "refractory_spread"):
            if getattr(self, name) < 0:
                msg = f"{name} must be >= 0, got {getattr(self, name)}"
                raise ConfigError(msg)
        if self.resolution_ns < 1:
            msg = f"resolution_ns must be >= 1, got {self.resolution_ns}"
            raise ConfigError(msg)
        if not 0.0 <= self.hot_pixel_fraction <= 0.01:
            msg = f"hot_pixel_fraction must be within [0, 0.01], got {self.hot_pixel_fraction}"
            raise ConfigError(msg)
        if not 0.0 <= self.threshold_drift < 0.5 or self.drift_period_s <= 0:
            got = f"{self.threshold_drift}, {self.drift_period_s}"
            msg = f"threshold_drift must be in [0, 0.5) and drift_period_s > 0, got {got}"
            raise ConfigError(msg)
        if self.log_eps <= 0:
            msg = f"log_eps must be > 0, got {self.log_eps}"
            raise ConfigError(msg)


_EMPTY = (np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.int64), np.empty(0, np.int8))


class EventSimulator:
    """Stateful event generator; feed frames in time order with :meth:`step`.

    Args:
        config: model parameters.
        log0: (H, W) log intensity of the first frame (initial reference).
        t0_ns: its time in ns.
        rng: source of threshold mismatch and noise; the only randomness.
    """

    def __init__(self, config: EventModelConfig, log0: np.ndarray, t0_ns: int, rng: np.random.Generator) -> None:
        self.config = config
        self.height, self.width = log0.shape
        self.rng = rng
        self.ref = log0.astype(np.float64).ravel().copy()
        self.prev = self.ref.copy()
        self.t_prev = int(t0_ns)
        floor = 0.01
        self.c_pos = np.maximum(rng.normal(config.c_pos, config.sigma, self.ref.size), floor)
        self.c_neg = np.maximum(rng.normal(config.c_neg, config.sigma, self.ref.size), floor)
        self.leak = config.leak_hz * self.c_pos
        self.last_ns = np.full(self.ref.size, np.iinfo(np.int64).min // 2, np.int64)
        self.refractory = np.full(self.ref.size, config.refractory_ns, np.int64)
        if config.refractory_spread > 0 and config.refractory_ns > 0:
            spread = rng.lognormal(0.0, config.refractory_spread, self.ref.size)
            self.refractory = np.rint(config.refractory_ns * spread).astype(np.int64)
        n_hot = round(config.hot_pixel_fraction * self.ref.size) if config.hot_pixel_hz > 0 else 0
        self.hot = rng.choice(self.ref.size, n_hot, replace=False) if n_hot else np.empty(0, np.int64)
        self.t0 = int(t0_ns)
        self.drift_phase = float(rng.uniform(0.0, 2.0 * np.pi))

    def step(self, log_frame: np.ndarray, t_ns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Events in (t_prev, t_ns] as (x u16, y u16, t int64 ns, p int8 +/-1), time-sorted.

        Event times are quantised to ``resolution_ns`` (1 us by default, as a DAVIS), so every
        wire format, including libcaer_cmp, carries them losslessly.
        """
        t_ns = int(t_ns)
        dt = t_ns - self.t_prev
        if dt <= 0 or dt % self.config.resolution_ns:
            res = self.config.resolution_ns
            msg = f"frames must advance by multiples of {res} ns: {t_ns} ns after {self.t_prev} ns"
            raise ValueError(msg)
        cur = log_frame.astype(np.float64).ravel()
        if self.config.leak_hz > 0:
            self.ref -= self.leak * (dt * 1e-9)
        diff = cur - self.ref
        pos = diff > 0
        thr = np.where(pos, self.c_pos, self.c_neg)
        if self.config.threshold_drift > 0:
            phase = 2.0 * np.pi * (t_ns - self.t0) * 1e-9 / self.config.drift_period_s + self.drift_phase
            thr = thr * (1.0 + self.config.threshold_drift * np.sin(phase))
        count = np.floor(np.abs(diff) / thr).astype(np.int64)
        pix = np.flatnonzero(count)
        events = self._crossings(pix, count[pix], pos[pix], thr[pix], cur, dt)
        noise = self._shot_noise(dt)
        hot = self._hot_pixels(dt)
        self.prev = cur
        self.t_prev = t_ns
        parts = [e for e in (events, noise, hot) if e[2].size]
        if not parts:
            return _EMPTY
        idx, t, p = (np.concatenate([e[k] for e in parts]) for k in range(3))
        order = np.argsort(t, kind="stable")
        idx, t, p = idx[order], t[order], p[order]
        return (idx % self.width).astype(np.uint16), (idx // self.width).astype(np.uint16), t, p

    def _crossings(
        self, pix: np.ndarray, count: np.ndarray, pos: np.ndarray, thr: np.ndarray, cur: np.ndarray, dt: int
    ):
        if pix.size == 0:
            return _EMPTY[2], _EMPTY[2], _EMPTY[3]
        sign = np.where(pos, 1.0, -1.0)
        ref0 = self.ref[pix]
        self.ref[pix] = ref0 + sign * count * thr
        total = int(count.sum())
        starts = np.cumsum(count) - count
        owner = np.repeat(np.arange(pix.size), count)
        k = np.arange(total) - starts[owner] + 1
        level = ref0[owner] + sign[owner] * k * thr[owner]
        l0 = self.prev[pix][owner]
        slope = (cur[pix] - self.prev[pix])[owner]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(np.abs(slope) > 1e-12, (level - l0) / slope, 1.0)
        res = self.config.resolution_ns
        ticks = np.clip(np.rint(np.clip(frac, 0.0, 1.0) * (dt // res)), 1, dt // res).astype(np.int64)
        t = self.t_prev + ticks * res
        ev_pix = pix[owner]
        keep = self._refractory(ev_pix, t, k) if self.config.refractory_ns > 0 else slice(None)
        return ev_pix[keep], t[keep], np.where(pos[owner], 1, -1).astype(np.int8)[keep]

    def _refractory(self, ev_pix: np.ndarray, t: np.ndarray, k: np.ndarray) -> np.ndarray:
        """Keep mask; processes the k-th crossing of all pixels together, so it is exact per pixel."""
        keep = np.zeros(t.size, bool)
        for rank in range(1, int(k.max()) + 1):
            sel = np.flatnonzero(k == rank)
            px = ev_pix[sel]
            ok = t[sel] >= self.last_ns[px] + self.refractory[px]
            keep[sel[ok]] = True
            self.last_ns[px[ok]] = t[sel[ok]]
        return keep

    def _shot_noise(self, dt: int):
        rate = self.config.shot_noise_hz
        if rate <= 0:
            return _EMPTY[2], _EMPTY[2], _EMPTY[3]
        n = int(self.rng.poisson(rate * dt * 1e-9 * self.ref.size))
        return self._random_events(self.rng.integers(0, self.ref.size, n), dt)

    def _hot_pixels(self, dt: int):
        """Each hot pixel fires Poisson(hot_pixel_hz * dt) events of random polarity."""
        if self.hot.size == 0:
            return _EMPTY[2], _EMPTY[2], _EMPTY[3]
        counts = self.rng.poisson(self.config.hot_pixel_hz * dt * 1e-9, self.hot.size)
        return self._random_events(np.repeat(self.hot, counts), dt)

    def _random_events(self, idx: np.ndarray, dt: int):
        """Events at flat pixels ``idx`` with uniform times in (t_prev, t_prev + dt] and random polarity."""
        n = idx.size
        res = self.config.resolution_ns
        t = self.t_prev + self.rng.integers(1, dt // res + 1, n) * res
        p = (self.rng.integers(0, 2, n) * 2 - 1).astype(np.int8)
        return idx.astype(np.int64), t.astype(np.int64), p
