"""White measurement noise on the in-process flight's ideal measurements: what the paper's
controller measures (Euler angles, their rates, altitude, vertical speed), each with its own
standard deviation, from a counter-based generator.

The noise of channel ``c`` at control tick ``k`` of a run is a pure function of (the run's
noise key, ``k``, ``c``): ``gauss(key, 2 (k CHANNELS + c))``, a standard normal made by
Box-Muller from two outputs of splitmix64 read at counters ``n`` and ``n + 1`` of the stream
the key starts (output ``n`` = ``mix64(key + (n + 1) GOLDEN)``). So a run's noise does not
depend on which other runs fly beside it, in what order, on which thread or in which process:
``gcs.lab.reproduce.run_inprocess`` (one run) and ``gcs.campaign.batch_kernels.fly_fleet``
(N runs) call the same ``measure`` and fly the same measurements.

A standard deviation of 0 passes that channel's truth through unchanged (not ``x + 0.0``): a
flight without noise is bit for bit the flight from the truth.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from protocols.types import F64Array

SENSOR_NOISE_NAMES: tuple[str, ...] = ("angle_rad", "rate_rad_s", "z_m", "vz_m_s")
"""The standard deviations of ``FlightSpec.sensor_noise``, in order: the measured yaw, pitch
and roll (rad), their rates (rad/s), the altitude's z (m, NED) and the vertical speed (m/s)."""

CHANNELS = 8
"""Noise channels: psi, theta, phi, their three rates, z, vz (``measure``'s ``out``)."""
OUT_YPR, OUT_YPR_RATE, OUT_Z, OUT_VZ = 0, 3, 6, 7
"""Where ``measure`` writes each measured quantity in its ``out`` (CHANNELS,)."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_MUL1 = np.uint64(0xBF58476D1CE4E5B9)
_MUL2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_ONE, _TWO = np.uint64(1), np.uint64(2)
_CH = np.uint64(CHANNELS)
_TWO_POW_M53 = 2.0 ** -53


def noise_key(seed: int) -> np.uint64:
    """The noise key of a run whose seed is ``seed``: the first word of
    ``numpy.random.SeedSequence(seed)`` (a campaign run's seed is its own spawn child of the
    campaign seed, so every run has its own stream)."""
    return np.random.SeedSequence(int(seed)).generate_state(1, dtype=np.uint64)[0]


def sigmas(sensor_noise: object) -> F64Array:
    """``FlightSpec.sensor_noise`` as the (4,) array ``measure`` takes; ValueError unless it is
    four finite numbers, each at least 0."""
    try:
        sigma = np.asarray(sensor_noise, dtype=np.float64)
    except (TypeError, ValueError):
        sigma = np.full(1, np.nan)
    if sigma.shape != (len(SENSOR_NOISE_NAMES),) or not (
            np.all(np.isfinite(sigma)) and np.all(sigma >= 0.0)):
        raise ValueError("sensor_noise must be four standard deviations, finite and at least 0 "
                         f"({', '.join(SENSOR_NOISE_NAMES)}), got {sensor_noise!r}")
    return sigma


@njit(cache=True)
def mix64(z: np.uint64) -> np.uint64:
    """splitmix64's output function."""
    z = (z ^ (z >> _S30)) * _MUL1
    z = (z ^ (z >> _S27)) * _MUL2
    return z ^ (z >> _S31)


@njit(cache=True)
def uniform(key: np.uint64, n: np.uint64) -> float:
    """Output ``n`` of the splitmix64 stream that starts at ``key``, as a float in (0, 1]."""
    h = mix64(key + (n + _ONE) * _GOLDEN)
    return (float(h >> _S11) + 1.0) * _TWO_POW_M53


@njit(cache=True)
def gauss(key: np.uint64, n: np.uint64) -> float:
    """A standard normal from outputs ``n`` and ``n + 1`` (Box-Muller, the cosine branch)."""
    u1 = uniform(key, n)
    u2 = uniform(key, n + _ONE)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@njit(cache=True)
def counter(k: int, c: int) -> np.uint64:
    """The stream's counter of channel ``c``'s normal at tick ``k``: 2 (k CHANNELS + c)."""
    return (np.uint64(k) * _CH + np.uint64(c)) * _TWO


@njit(cache=True)
def _noisy(x: float, sigma: float, key: np.uint64, k: int, c: int) -> float:
    if sigma == 0.0:
        return x
    return x + sigma * gauss(key, counter(k, c))


@njit(cache=True)
def measure(key: np.uint64, k: int, sigma: F64Array, ypr: F64Array, ypr_rate: F64Array,
            z_ned_m: float, vz_ned_m_s: float, out: F64Array) -> None:
    """Tick ``k``'s measurement into ``out`` (CHANNELS,): the truth plus white noise of the
    standard deviations ``sigma`` (``SENSOR_NOISE_NAMES``)."""
    for j in range(3):
        out[OUT_YPR + j] = _noisy(ypr[j], sigma[0], key, k, OUT_YPR + j)
        out[OUT_YPR_RATE + j] = _noisy(ypr_rate[j], sigma[1], key, k, OUT_YPR_RATE + j)
    out[OUT_Z] = _noisy(z_ned_m, sigma[2], key, k, OUT_Z)
    out[OUT_VZ] = _noisy(vz_ned_m_s, sigma[3], key, k, OUT_VZ)


@njit(cache=True)
def draws(key: np.uint64, k0: int, ticks: int, c: int, out: F64Array) -> None:
    """Channel ``c``'s standard normals of ticks ``k0`` to ``k0 + ticks - 1`` into ``out``
    (what ``measure`` adds, over sigma): for checking the generator's statistics."""
    for j in range(ticks):
        out[j] = gauss(key, counter(k0 + j, c))
