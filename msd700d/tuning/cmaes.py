"""A small CMA-ES (Hansen's covariance matrix adaptation evolution strategy), ask/tell.

Why this and not Nelder–Mead: a tune's cost is replays, and CMA-ES asks for a whole
population at once (10 points for 9 keys), which a process pool evaluates side by side;
Nelder–Mead asks for one or two points at a time and would leave the cores idle. It is
also robust to the objective's flat directions (a key that barely matters on a log) and
needs no gradient. The search space is the unit box of ``tuning.keys``; points outside
are evaluated at their projection onto the box plus a penalty on the distance, so the
search is pulled back without the distribution collapsing on a bound.

Deterministic: the same seed, start and objective values give the same points.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class CmaEs:
    x0: np.ndarray
    sigma: float = 0.2
    seed: int = 0
    popsize: int = 0
    generation: int = 0
    best_x: np.ndarray | None = None
    best_f: float = math.inf
    history: list[float] = field(default_factory=list)  # best value after each generation

    def __post_init__(self) -> None:
        n = len(self.x0)
        self.n = n
        self.mean = np.array(self.x0, dtype=float)
        self.rng = np.random.default_rng(self.seed)
        lam = self.popsize or 4 + int(3 * math.log(n))
        self.popsize = lam
        mu = lam // 2
        w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
        self.weights = w / w.sum()
        self.mueff = 1.0 / float(np.sum(self.weights**2))
        me = self.mueff
        self.cc = (4 + me / n) / (n + 4 + 2 * me / n)
        self.cs = (me + 2) / (n + me + 5)
        self.c1 = 2 / ((n + 1.3) ** 2 + me)
        self.cmu = min(1 - self.c1, 2 * (me - 2 + 1 / me) / ((n + 2) ** 2 + me))
        self.damps = 1 + 2 * max(0.0, math.sqrt((me - 1) / (n + 1)) - 1) + self.cs
        self.chi_n = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
        self.pc = np.zeros(n)
        self.ps = np.zeros(n)
        self.C = np.eye(n)
        self.B = np.eye(n)
        self.D = np.ones(n)

    def ask(self) -> list[np.ndarray]:
        """The next population (points may lie outside the unit box; see :func:`clip`)."""
        z = self.rng.standard_normal((self.popsize, self.n))
        y = z @ (self.B * self.D).T
        self._y = y
        return [self.mean + self.sigma * yi for yi in y]

    def tell(self, values: list[float]) -> None:
        """The objective values of the last population, in the order asked."""
        f = np.array(
            [
                v + boundary_penalty(self.mean + self.sigma * y)
                for v, y in zip(values, self._y, strict=True)
            ]
        )
        f = np.where(np.isfinite(f), f, np.finfo(float).max)
        order = np.argsort(f, kind="stable")
        for i in order[:1]:
            if f[i] < self.best_f:
                self.best_f = float(f[i])
                self.best_x = clip(self.mean + self.sigma * self._y[i])
        mu = len(self.weights)
        ysel = self._y[order[:mu]]
        yw = self.weights @ ysel
        self.mean = self.mean + self.sigma * yw
        inv_sqrt_c = self.B @ np.diag(1 / self.D) @ self.B.T
        self.ps = (1 - self.cs) * self.ps + math.sqrt(self.cs * (2 - self.cs) * self.mueff) * (
            inv_sqrt_c @ yw
        )
        self.generation += 1
        norm_ps = float(np.linalg.norm(self.ps))
        hsig = norm_ps / math.sqrt(1 - (1 - self.cs) ** (2 * self.generation)) / self.chi_n < (
            1.4 + 2 / (self.n + 1)
        )
        self.pc = (1 - self.cc) * self.pc + hsig * math.sqrt(
            self.cc * (2 - self.cc) * self.mueff
        ) * yw
        rank_mu = (ysel.T * self.weights) @ ysel
        self.C = (
            (1 - self.c1 - self.cmu) * self.C
            + self.c1 * (np.outer(self.pc, self.pc) + (1 - hsig) * self.cc * (2 - self.cc) * self.C)
            + self.cmu * rank_mu
        )
        self.sigma *= math.exp((self.cs / self.damps) * (norm_ps / self.chi_n - 1))
        self.C = 0.5 * (self.C + self.C.T)
        d2, self.B = np.linalg.eigh(self.C)
        self.D = np.sqrt(np.maximum(d2, 1e-20))
        self.history.append(self.best_f)

    def spread(self) -> float:
        """The largest standard deviation of the search distribution, in box units."""
        return self.sigma * float(np.sqrt(np.max(np.diag(self.C))))


def clip(x: np.ndarray) -> np.ndarray:
    out: np.ndarray = np.clip(x, 0.0, 1.0)
    return out


def boundary_penalty(x: np.ndarray) -> float:
    """Squared distance outside the unit box, scaled so a step outside always costs."""
    out = x - clip(x)
    return 100.0 * float(out @ out)
