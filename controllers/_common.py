"""Pieces shared by the coupling laws: gain schedules, the χ library, the scattering solve.

χ functions (Chopra & Spong (24)–(29), Theorems 6, 7) act componentwise on the output
difference z = y_j − y_i and carry their gain: χ(z) = K·f(z).

=============  ===================  =======================================================
name           χ(z)                 properties
=============  ===================  =======================================================
linear         K z                  odd, z χ > 0, strictly increasing
tanh           K tanh(a z)          odd, z χ > 0, strictly increasing, bounded by K
sin            K sin(a z)           odd; z χ > 0 and increasing only for |a z| < π/2
saturation     K clip(z, ±limit)    odd, z χ > 0, non-decreasing (flat beyond ±limit)
cubic          K z³                 odd, z χ > 0, strictly increasing (flat at 0)
=============  ===================  =======================================================

The scattering solve (docs/theory.md §4.1): at an edge end with own output y and incoming wave
s, find ŷ with  b ŷ + w χ(ŷ − y) = √(2b) s.  For non-decreasing χ with χ(0) = 0 the left
side is strictly increasing in ŷ, so the root is unique, and it lies between y and c/b
(c = √(2b) s): at ŷ = y the residual is b y − c, at ŷ = c/b it is w χ(c/b − y), of the
opposite sign. `solve_scattering` runs a bracketed Newton iteration on that interval
(a Newton step that leaves the bracket is replaced by bisection), componentwise.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

CHI_NAMES = ("linear", "tanh", "sin", "saturation", "cubic")


def vec(x: Any) -> np.ndarray:
    """A float64 vector view of a port value (float or array)."""
    return np.atleast_1d(np.asarray(x, dtype=float)).ravel()


def out(x: np.ndarray) -> Any:
    """A port value from a vector: a float for size 1, else the array."""
    return float(x[0]) if x.size == 1 else x


def nbr_sum(terms: np.ndarray) -> Any:
    """Σ_k terms[k] over the neighbour entries, in slot order, from 0.0: one rounding per
    addition. numpy's sum and dot regroup terms (pairwise, blocked), so a law that used them
    could not be reproduced bit for bit by the compiled loop or a batch step; this order can.
    terms: shape (n,) gives a float, (n, d) a vector of d."""
    if terms.ndim == 1:
        acc = 0.0
        for x in terms.tolist():
            acc += x
        return acc
    acc = np.zeros(terms.shape[1])
    for row in terms:
        acc += row
    return acc


def own_rows(port, name: str = "y") -> np.ndarray:
    """A batch step's own-signal port as (agents × size) floats; every agent needs one."""
    if not port.present.all():
        raise ValueError(f"{name}: agents {np.flatnonzero(~port.present).tolist()} (rows) have "
                         "received no value yet")
    return np.asarray(port.values, dtype=float)


def self_dot(rows: np.ndarray) -> np.ndarray:
    """Per row r @ r (A × d → A), as the per-agent step computes it: one product for d = 1
    (vectorized), numpy's own dot for each row otherwise (its grouping is numpy's)."""
    if rows.shape[1] == 1:
        return rows[:, 0] * rows[:, 0]
    return np.array([float(r @ r) for r in rows])


def edge_key(source: str, meta: Mapping[str, Any] | None) -> Any:
    """The key of a neighbour entry for per-edge state: the (src, dst) edge if known."""
    if meta and meta.get("edge") is not None:
        e = meta["edge"]
        return (int(e[0]), int(e[1]))
    return source


class GainSchedule:
    """A gain K(t): a number, or a table {t = [...], value = [...], interp = "previous"|"linear"}.

    "previous" (default) holds each value from its time to the next (a switching gain,
    piecewise continuous as Theorems 3/4 require); "linear" interpolates. Beyond the ends
    of the table the end values are held.
    """

    def __init__(self, spec: Any, name: str = "K"):
        self.name = name
        if isinstance(spec, Mapping):
            unknown = set(spec) - {"t", "value", "interp"}
            if unknown:
                raise ValueError(f"{name}: unknown key {sorted(unknown)[0]!r} in the gain table "
                                 "(known: t, value, interp)")
            try:
                self.t = np.asarray(spec["t"], dtype=float)
                self.v = np.asarray(spec["value"], dtype=float)
            except KeyError as exc:
                raise ValueError(f"{name}: a gain table needs t = [...] and value = [...] "
                                 f"(missing {exc.args[0]!r})") from None
            self.interp = spec.get("interp", "previous")
            if self.interp not in ("previous", "linear"):
                raise ValueError(f"{name}.interp = {self.interp!r}: use 'previous' or 'linear'")
            if self.t.ndim != 1 or self.t.shape != self.v.shape or self.t.size == 0:
                raise ValueError(f"{name}: t and value must be lists of the same non-zero length")
            if np.any(np.diff(self.t) <= 0):
                raise ValueError(f"{name}: t must be strictly increasing")
            self.constant = None
        else:
            try:
                self.constant = float(spec)
            except (TypeError, ValueError):
                raise ValueError(f"{name} = {spec!r}: give a number or a table "
                                 "{t = [...], value = [...]}") from None
            self.t = np.array([0.0])
            self.v = np.array([self.constant])
        if not np.all(np.isfinite(self.v)):
            raise ValueError(f"{name}: gains must be finite")

    @property
    def lower(self) -> float:
        return float(self.v.min())

    @property
    def upper(self) -> float:
        return float(self.v.max())

    def __call__(self, t: float) -> float:
        if self.constant is not None:
            return self.constant
        if self.interp == "linear":
            return float(np.interp(t, self.t, self.v))
        k = int(np.searchsorted(self.t, t, side="right")) - 1
        return float(self.v[max(k, 0)])


class StaticChi:
    """A static coupling nonlinearity χ(z) = K f(z), componentwise."""

    def __init__(self, name: str = "linear", K: float = 1.0, a: float = 1.0, limit: float = 1.0):
        if name not in CHI_NAMES:
            raise ValueError(f"chi = {name!r}: unknown coupling function (known: "
                             f"{', '.join(CHI_NAMES)}, spring_damper)")
        if not (K > 0 and math.isfinite(K)):
            raise ValueError(f"K = {K!r}: the coupling gain must be > 0")
        if name in ("tanh", "sin") and not a > 0:
            raise ValueError(f"a = {a!r}: the slope of {name} must be > 0")
        if name == "saturation" and not limit > 0:
            raise ValueError(f"limit = {limit!r}: the saturation limit must be > 0")
        self.name, self.K, self.a, self.limit = name, float(K), float(a), float(limit)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        K, a = self.K, self.a
        if self.name == "linear":
            return K * z
        if self.name == "tanh":
            return K * np.tanh(a * z)
        if self.name == "sin":
            return K * np.sin(a * z)
        if self.name == "saturation":
            return K * np.clip(z, -self.limit, self.limit)
        return K * z ** 3

    def deriv(self, z: np.ndarray) -> np.ndarray:
        K, a = self.K, self.a
        if self.name == "linear":
            return np.full_like(z, K)
        if self.name == "tanh":
            return K * a / np.cosh(a * z) ** 2
        if self.name == "sin":
            return K * a * np.cos(a * z)
        if self.name == "saturation":
            return np.where(np.abs(z) < self.limit, K, 0.0)
        return 3.0 * K * z ** 2

    @property
    def monotone(self) -> bool:
        """Non-decreasing on all of R (sin is not)."""
        return self.name != "sin"

    def max_negative_slope(self) -> float:
        """sup of −χ'(z): how much b must exceed for the scattering solve to stay unique."""
        return self.K * self.a if self.name == "sin" else 0.0


def solve_scattering(c: np.ndarray, y: np.ndarray, b: float, f, df, bound: float | None = None,
                     tol: float = 4e-16, max_iter: int = 100) -> np.ndarray:
    """Solve b x + f(x − y) = c componentwise for x.

    The left side must be strictly increasing in x. For f non-decreasing with f(0) = 0
    the root lies in [min(y, c/b), max(y, c/b)]; for a bounded f (|f| ≤ `bound`, e.g. a
    sin with b > K) in [(c − bound)/b, (c + bound)/b]. Bracketed Newton on that interval;
    returns x with the residual at round-off level. `f` and `df` take and return arrays.
    """
    c = np.asarray(c, dtype=float)
    y = np.asarray(y, dtype=float)
    if bound is None:
        lo = np.minimum(y, c / b)
        hi = np.maximum(y, c / b)
    else:
        lo = (c - bound) / b
        hi = (c + bound) / b
    x = 0.5 * (lo + hi)
    scale = np.maximum(1.0, np.abs(c) + b * np.abs(y))
    for _ in range(max_iter):
        g = b * x + f(x - y) - c
        if np.all(np.abs(g) <= tol * scale * 4):
            return x
        # shrink the bracket with the sign of the residual (g is increasing in x)
        pos = g > 0
        hi = np.where(pos, x, hi)
        lo = np.where(pos, lo, x)
        d = b + df(x - y)
        step = np.where(d > 0, g / np.where(d > 0, d, 1.0), np.inf)
        xn = x - step
        inside = (xn > lo) & (xn < hi) & np.isfinite(xn)
        xn = np.where(inside, xn, 0.5 * (lo + hi))
        if np.all(xn == x) or np.all(hi - lo <= 2 * np.finfo(float).eps * np.maximum(1.0, np.abs(x))):
            return xn
        x = xn
    return x


def per_agent(value: Any, agent: int | None, n: int | None, name: str) -> Any:
    """Pick this agent's entry of a per-agent list (when the expansion did not already)."""
    if isinstance(value, (list, tuple)) and not isinstance(value, str):
        if agent is None or n is None or len(value) != n:
            raise ValueError(f"{name} = {value!r}: a list is one value per agent; the controller "
                             "does not know its agent number or the list has the wrong length")
        return value[agent - 1]
    return value
