"""Warm starts of the recovery NLPs (issue 23, section 4): a solved recovery's constraint
multipliers mapped onto another problem's constraints (another horizon, control interval or
RK4 step), so that IPOPT starts near the optimum in its duals as well as in its primal.

Each constraint block of an NLP is recorded as it is added (``Rows``): its name, the time of
each of its points, its rows per point and their layout, and whether its multiplier is a
density. A multiplier of a constraint imposed at every RK4 step (or every control interval) is
that step's (interval's) share of a density in time: on a grid of half the step it is half as
large. The dynamics' multipliers are the discrete costate (no such factor), and so are the
start's and the terminal set's. Mapped by block and row, by linear interpolation in time; a
point beyond the source's horizon gets zero (the source says nothing there).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Block:
    name: str
    times: tuple            # the time of each point (s)
    sub: int                # rows per point
    point_major: bool       # rows point after point (vec of a matrix) or sub-block after sub-block
    density: str | None     # "step" or "interval": the multiplier scales with that length; None: it does not

    @property
    def rows(self) -> int:
        return len(self.times) * self.sub

    def table(self, lam: np.ndarray) -> np.ndarray:
        """The block's multipliers as (points, sub)."""
        m = len(self.times)
        return lam.reshape(m, self.sub) if self.point_major else lam.reshape(self.sub, m).T

    def rows_of(self, table: np.ndarray) -> np.ndarray:
        return table.ravel() if self.point_major else table.T.ravel()


class Rows:
    """The constraint blocks of an Opti, recorded as they are added (``add``, in place of
    ``subject_to``)."""

    def __init__(self, opti):
        self.opti, self.blocks = opti, []

    def add(self, constraint, name: str, times, point_major: bool = True, density: str | None = None):
        n0 = self.opti.ng
        self.opti.subject_to(constraint)
        times = tuple(float(t) for t in np.atleast_1d(times))
        rows = self.opti.ng - n0
        if rows % len(times):
            raise ValueError(f"constraint block {name}: {rows} rows over {len(times)} points")
        self.blocks.append(Block(name, times, rows // len(times), point_major, density))


@dataclass
class Duals:
    """A solve's constraint multipliers (CasADi's lam_g) with the blocks and lengths they belong to."""
    blocks: tuple
    lam_g: np.ndarray
    lengths: dict           # {"step": s, "interval": s}
    admissible: object = None   # the admissible set of the problem solved (its bounds: another set's do not map)

    @classmethod
    def of(cls, blocks, sol, method, admissible=None) -> "Duals":
        """A solve's (CasADi's answer ``sol``) on the NLP of ``blocks`` under ``method`` and ``admissible``."""
        return cls(tuple(blocks), np.array(sol["lam_g"]).ravel(), lengths(method), admissible)


def lengths(method) -> dict:
    """The lengths a density's multiplier scales with, under a recovery Method."""
    return {"step": method.step, "interval": method.control_interval}


def mapped(src: Duals, blocks, method) -> np.ndarray:
    """``src``'s multipliers on the constraints ``blocks`` (another NLP of the same recovery
    problem, under ``method``): by block name, interpolated in time and scaled by the ratio of
    the densities' lengths; zero for a block the source does not have."""
    new_lengths = lengths(method)
    by_name, at = {}, 0
    for b in src.blocks:
        by_name[b.name] = (b, src.lam_g[at:at + b.rows])
        at += b.rows
    out = []
    for b in blocks:
        s = by_name.get(b.name)
        if s is None or s[0].sub != b.sub:
            out.append(np.zeros(b.rows))
            continue
        sb, lam = s
        old, t_old, t_new = sb.table(lam), np.asarray(sb.times), np.asarray(b.times)
        if len(t_old) == 1 or len(t_new) == 1:   # a point constraint (start, end): as it is
            new = np.repeat(old[-1:] if len(t_old) > 1 else old, len(t_new), axis=0)
        else:
            new = np.column_stack([np.interp(t_new, t_old, old[:, j], right=0.0) for j in range(b.sub)])
        if b.density is not None:
            new = new * (new_lengths[b.density] / src.lengths[b.density])
        out.append(b.rows_of(new))
    return np.concatenate(out) if out else np.zeros(0)
