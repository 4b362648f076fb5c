"""Explicit Runge-Kutta methods as data: their Butcher tableaux.

A method is ``(A, b, c)`` with ``c = A @ 1`` and ``sum(b) = 1`` (checked on construction);
an embedded pair adds the lower-order weights ``b_low`` for error control. The kernels in
:mod:`mcsim.kernels` integrate any tableau given here; nothing else distinguishes the methods.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "ButcherTableau",
    "RK4",
    "RK3",
    "HEUN2",
    "RK6",
    "DOPRI54",
    "FIXED_METHODS",
    "ADAPTIVE_METHODS",
    "stability_function",
    "max_stable_step",
]


@dataclass(frozen=True)
class ButcherTableau:
    """An explicit Runge-Kutta method.

    Attributes
    ----------
    name : str
    order : int
        Order of the propagated solution (``b``).
    A, b, c : arrays
        Strictly lower-triangular ``A`` (s x s), weights ``b`` and nodes ``c`` (s).
    b_low : array or None
        Weights of the embedded solution of order ``order_low`` (adaptive methods).
    fsal : bool
        First-same-as-last: the last stage is the derivative at the new point.
    """

    name: str
    order: int
    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    b_low: np.ndarray | None = None
    order_low: int = 0
    fsal: bool = False
    stages: int = field(init=False)

    def __post_init__(self):
        A = np.asarray(self.A, dtype=float)
        s = A.shape[0]
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", np.asarray(self.b, dtype=float))
        object.__setattr__(self, "c", np.asarray(self.c, dtype=float))
        if self.b_low is not None:
            object.__setattr__(self, "b_low", np.asarray(self.b_low, dtype=float))
        object.__setattr__(self, "stages", s)
        if A.shape != (s, s) or np.any(np.triu(A) != 0):
            raise ValueError(f"{self.name}: A must be strictly lower triangular")
        if not np.allclose(A.sum(axis=1), self.c, rtol=0, atol=1e-14):
            raise ValueError(f"{self.name}: c != A @ 1")
        if abs(self.b.sum() - 1.0) > 1e-14:
            raise ValueError(f"{self.name}: sum(b) != 1")
        if self.b_low is not None and abs(self.b_low.sum() - 1.0) > 1e-14:
            raise ValueError(f"{self.name}: sum(b_low) != 1")

    @property
    def error_weights(self) -> np.ndarray:
        """``b - b_low``: the local error estimate's weights."""
        return self.b - self.b_low


RK4 = ButcherTableau(
    name="rk4",
    order=4,
    A=[[0, 0, 0, 0], [0.5, 0, 0, 0], [0, 0.5, 0, 0], [0, 0, 1.0, 0]],
    b=[1 / 6, 1 / 3, 1 / 3, 1 / 6],
    c=[0, 0.5, 0.5, 1.0],
)

RK3 = ButcherTableau(  # Kutta's third-order method
    name="rk3", order=3, A=[[0, 0, 0], [0.5, 0, 0], [-1.0, 2.0, 0]], b=[1 / 6, 2 / 3, 1 / 6], c=[0, 0.5, 1.0]
)

HEUN2 = ButcherTableau(name="heun2", order=2, A=[[0, 0], [1.0, 0]], b=[0.5, 0.5], c=[0, 1.0])

DOPRI54 = ButcherTableau(  # Dormand & Prince (1980), 5(4), FSAL
    name="dopri54",
    order=5,
    order_low=4,
    fsal=True,
    A=[
        [0, 0, 0, 0, 0, 0, 0],
        [1 / 5, 0, 0, 0, 0, 0, 0],
        [3 / 40, 9 / 40, 0, 0, 0, 0, 0],
        [44 / 45, -56 / 15, 32 / 9, 0, 0, 0, 0],
        [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729, 0, 0, 0],
        [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656, 0, 0],
        [35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
    ],
    b=[35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0],
    b_low=[5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40],
    c=[0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0],
)

RK6 = ButcherTableau(  # Butcher's sixth-order, seven-stage method (1964)
    name="rk6",
    order=6,
    A=[
        [0, 0, 0, 0, 0, 0, 0],
        [1 / 3, 0, 0, 0, 0, 0, 0],
        [0, 2 / 3, 0, 0, 0, 0, 0],
        [1 / 12, 1 / 3, -1 / 12, 0, 0, 0, 0],
        [-1 / 16, 9 / 8, -3 / 16, -3 / 8, 0, 0, 0],
        [0, 9 / 8, -3 / 8, -3 / 4, 1 / 2, 0, 0],
        [9 / 44, -9 / 11, 63 / 44, 18 / 11, 0, -16 / 11, 0],
    ],
    b=[11 / 120, 0, 27 / 40, 27 / 40, -4 / 15, -4 / 15, 11 / 120],
    c=[0, 1 / 3, 2 / 3, 1 / 3, 1 / 2, 1 / 2, 1.0],
)

FIXED_METHODS = {t.name: t for t in (RK4, RK3, HEUN2, RK6)}
ADAPTIVE_METHODS = {t.name: t for t in (DOPRI54,)}


def stability_function(tab: ButcherTableau, z):
    """``R(z) = 1 + z b^T (I - z A)^-1 1``: one step of ``y' = lambda y`` multiplies y by R(lambda h)."""
    z = np.atleast_1d(np.asarray(z, dtype=complex))
    s = tab.stages
    out = np.empty_like(z)
    # the systems solved as one stack (LAPACK per matrix, as one by one: the same numbers), the
    # products one by one as before; a third of the stability guard's time
    x = np.linalg.solve(np.eye(s) - z[:, None, None] * tab.A, np.ones((z.size, s, 1)))[..., 0]
    for i, zi in enumerate(z):
        out[i] = 1.0 + zi * tab.b @ x[i]
    return out


def max_stable_step(tab: ButcherTableau, eigenvalues) -> float:
    """Largest h with ``|R(lambda h)| <= 1`` for every eigenvalue (``Re lambda < 0``).

    Found by bisection on the scale of h (the stability regions of these methods are connected
    along each ray from the origin over the range that matters).
    """
    lam = np.asarray(eigenvalues, dtype=complex)
    lam = lam[np.abs(lam) > 0]
    if lam.size == 0:
        return np.inf

    def stable(h):
        return np.all(np.abs(stability_function(tab, lam * h)) <= 1.0 + 1e-12)

    hi = 1.0 / np.max(np.abs(lam))
    while stable(hi):
        hi *= 2.0
    lo = 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stable(mid) else (lo, mid)
    return lo
