"""OpenDRIVE reference lines: line, arc, spiral, poly3 and paramPoly3 geometries sampled along s, s mapped
to arc length (the package docstring says how)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]

SAMPLE_STEP_M = 0.5  # reference line sampling along s
QUAD_STEP_M = 0.25  # arc-length quadrature cell of spirals and polynomial curves
_GL_X, _GL_W = np.polynomial.legendre.leggauss(5)  # 5-point Gauss-Legendre on [-1, 1]
NEWTON_STEPS = 3
S_EPS = 1e-6  # samples closer than this along s are one sample

Cubic = tuple[float, float, float, float, float]  # (start, a, b, c, d)


def cubic_at(records: list[Cubic], s: F64) -> F64:
    """Piecewise cubic ``a + b ds + c ds^2 + d ds^3`` with ds = s - start of the record in force at s
    (the last record whose start is <= s; the first one before it). No records: 0."""
    s = np.asarray(s, dtype=np.float64)
    if not records:
        return np.zeros_like(s)
    starts = np.array([r[0] for r in records])
    k = np.clip(np.searchsorted(starts, s + S_EPS, side="right") - 1, 0, len(records) - 1)
    coef = np.array([r[1:] for r in records])[k]  # (N, 4)
    ds = s - starts[k]
    return coef[:, 0] + ds * (coef[:, 1] + ds * (coef[:, 2] + ds * coef[:, 3]))


def _quad(f: Callable[[F64], F64], a: F64, b: F64) -> F64:
    """Gauss-Legendre integral of ``f`` over each [a, b] (vectorized; f maps (N, 5) -> (N, 5) or (N, 5, k))."""
    half = (b - a) / 2.0
    t = ((a + b) / 2.0)[:, None] + half[:, None] * _GL_X[None, :]
    v = f(t)
    if v.ndim == 3:
        return np.einsum("nqk,q->nk", v, _GL_W) * half[:, None]
    return (v @ _GL_W) * half


class _Cumulative:
    """Integral of ``f`` from 0 to any p in [0, p_max]: exact per quadrature cell plus the cell's remainder."""

    def __init__(self, f: Callable[[F64], F64], p_max: float, cells: int) -> None:
        self.f = f
        self.grid = np.linspace(0.0, p_max, cells + 1)
        parts = _quad(f, self.grid[:-1], self.grid[1:])
        self.cum = np.concatenate([np.zeros((1, *parts.shape[1:])), np.cumsum(parts, axis=0)])

    def __call__(self, p: F64) -> F64:
        j = np.clip(np.searchsorted(self.grid, p, side="right") - 1, 0, len(self.grid) - 2)
        return self.cum[j] + _quad(self.f, self.grid[j], p)


@dataclass(frozen=True)
class Geometry:
    """One ``<geometry>`` of a plan view: start (s, x, y, hdg), length, and its kind's parameters.

    ``kind``: ``line``; ``arc`` (curvature,); ``spiral`` (curvStart, curvEnd); ``poly3`` (a, b, c, d);
    ``paramPoly3`` (aU, bU, cU, dU, aV, bV, cV, dV) with ``p_range`` ``arcLength`` or ``normalized``.
    """

    s: float
    x: float
    y: float
    hdg: float
    length: float
    kind: str
    params: tuple[float, ...] = ()
    p_range: str = "arcLength"

    def local(self, ds: F64) -> tuple[F64, F64, F64]:
        """(u, v, heading change) at arc length ``ds`` from the start, in the start's frame (u along hdg)."""
        ds = np.clip(np.asarray(ds, dtype=np.float64), 0.0, self.length)
        if self.kind == "line" or (self.kind == "arc" and self.params[0] == 0.0):
            return ds, np.zeros_like(ds), np.zeros_like(ds)
        if self.kind == "arc":
            k = self.params[0]
            return np.sin(k * ds) / k, (1.0 - np.cos(k * ds)) / k, k * ds
        cells = max(1, math.ceil(self.length / QUAD_STEP_M))
        if self.kind == "spiral":
            k0, k1 = self.params
            dk = (k1 - k0) / self.length if self.length > 0 else 0.0

            def heading(t: F64) -> F64:
                return k0 * t + 0.5 * dk * t * t

            def unit(t: F64) -> F64:
                h = heading(t)
                return np.stack([np.cos(h), np.sin(h)], axis=-1)

            uv = _Cumulative(unit, self.length, cells)(ds)
            return uv[:, 0], uv[:, 1], heading(ds)
        if self.kind == "poly3":
            a, b, c, d = self.params
            u = _arc_to_param(lambda t: np.sqrt(1.0 + (b + 2 * c * t + 3 * d * t * t) ** 2), self.length, ds, cells)
            return u, a + u * (b + u * (c + u * d)), np.arctan(b + 2 * c * u + 3 * d * u * u)
        if self.kind == "paramPoly3":
            au, bu, cu, du, av, bv, cv, dv = self.params
            p_max = 1.0 if self.p_range == "normalized" else self.length

            def du_dv(t: F64) -> tuple[F64, F64]:
                return bu + 2 * cu * t + 3 * du * t * t, bv + 2 * cv * t + 3 * dv * t * t

            def speed(t: F64) -> F64:
                du_, dv_ = du_dv(t)
                return np.hypot(du_, dv_)

            total = float(_Cumulative(speed, p_max, cells)(np.array([p_max]))[0])
            # s runs along the curve's true arc length, scaled so that the curve ends at the geometry's length
            p = _arc_to_param(speed, p_max, ds * (total / self.length if self.length > 0 else 0.0), cells)
            du_, dv_ = du_dv(p)
            return au + p * (bu + p * (cu + p * du)), av + p * (bv + p * (cv + p * dv)), np.arctan2(dv_, du_)
        raise AssertionError(self.kind)  # kinds are checked when parsed

    def at(self, ds: F64) -> tuple[F64, F64, F64]:
        """World (x, y, heading) at arc length ``ds`` from the geometry's start."""
        u, v, dh = self.local(ds)
        c, s = math.cos(self.hdg), math.sin(self.hdg)
        return self.x + c * u - s * v, self.y + s * u + c * v, self.hdg + dh


def _arc_to_param(speed: Callable[[F64], F64], p_max: float, arc: F64, cells: int) -> F64:
    """Parameter p in [0, p_max] at which the curve with |dC/dp| = ``speed`` has run ``arc`` (Newton)."""
    cum = _Cumulative(speed, p_max, cells)
    table = cum.cum
    p = np.interp(arc, table, cum.grid)
    for _ in range(NEWTON_STEPS):
        p = np.clip(p - (cum(p) - arc) / np.maximum(speed(p), 1e-12), 0.0, p_max)
    return p


@dataclass
class RefLine:
    geometries: list[Geometry]

    def at(self, s: F64) -> tuple[F64, F64, F64]:
        """(x, y, heading) of the reference line at road coordinates ``s``."""
        s = np.asarray(s, dtype=np.float64)
        starts = np.array([g.s for g in self.geometries])
        k = np.clip(np.searchsorted(starts, s + S_EPS, side="right") - 1, 0, len(starts) - 1)
        x, y, h = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        for i in np.unique(k):
            m = k == i
            g = self.geometries[i]
            x[m], y[m], h[m] = g.at(s[m] - g.s)
        return x, y, h
