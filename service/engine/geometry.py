"""Farm geometry as the optimiser sees it: who is downstream of whom, for one wind direction.

A turbine's power depends on its own yaw and on the yaws of the turbines whose wakes reach it.
Which those are follows from the layout and the wind direction alone (no wake model): a wake
stays inside a cone that starts about a rotor wide and widens linearly downstream (the
Gaussian wake's width grows as ``k* x`` with ``k*`` of a few hundredths; the cone is drawn
wider than that to include the deflection of a yawed wake). The sets derived here are the
same for every fidelity, the LES included.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True)
class WakeCone:
    """The region a turbine's wake may reach, in rotor diameters.

    Attributes:
        half_width: Half-width of the cone at the rotor [D] (wake half-width plus deflection).
        spread: Growth of the half-width per diameter downstream [-].
        min_distance: Turbines less than this far downstream [D] are not counted as in the
            wake (side-by-side turbines).
    """

    half_width: float = 1.5
    spread: float = 0.08
    min_distance: float = 0.5

    def __post_init__(self) -> None:
        for name in ("half_width", "spread", "min_distance"):
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"WakeCone.{name}: expected a finite number >= 0, got {value!r}")


def wind_frame(
    layout: Sequence[tuple[float, float]], wind_direction: float
) -> tuple[np.ndarray, np.ndarray]:
    """Downstream and crosswind coordinates of every turbine.

    Args:
        layout: ``n`` turbine positions ``(x, y)`` [m]; x east, y north.
        wind_direction: Meteorological direction the wind comes from [deg] (270: westerly).

    Returns:
        ``(along, across)``: two ``(n,)`` arrays [m]; ``along`` grows downstream.
    """
    xy = np.asarray(layout, dtype=float).reshape(-1, 2)
    phi = math.radians(wind_direction)
    towards = -np.array([math.sin(phi), math.cos(phi)])  # unit vector the wind blows along
    normal = np.array([-towards[1], towards[0]])
    return xy @ towards, xy @ normal


def downstream_sets(
    layout: Sequence[tuple[float, float]],
    wind_direction: float,
    rotor_diameter: float,
    cone: WakeCone | None = None,
) -> list[frozenset[int]]:
    """For each turbine, the turbines inside its wake cone.

    Args:
        layout: ``n`` turbine positions [m].
        wind_direction: Wind direction [deg].
        rotor_diameter: Rotor diameter D [m].
        cone: The cone; ``WakeCone()`` by default.

    Returns:
        ``n`` sets of turbine indices (the turbine itself excluded).
    """
    cone = cone or WakeCone()
    along, across = wind_frame(layout, wind_direction)
    dx = (along[None, :] - along[:, None]) / rotor_diameter  # [i, j]: j downstream of i by
    dy = np.abs(across[None, :] - across[:, None]) / rotor_diameter
    inside = (dx > cone.min_distance) & (dy < cone.half_width + cone.spread * dx)
    return [frozenset(np.flatnonzero(row).tolist()) for row in inside]


def sweep_waves(
    controlled: Sequence[int],
    layout: Sequence[tuple[float, float]],
    downstream: Sequence[frozenset[int]],
    wind_direction: float,
) -> list[list[int]]:
    """Group the controlled turbines into waves that can be perturbed in one evaluation.

    Two turbines share a wave only when their closed influence sets (the turbine and its
    downstream set) are disjoint: every turbine whose power a change can reach is then
    attributed to exactly one perturbed turbine. A turbine comes in a later wave than every
    controlled turbine whose wake reaches it, so that (as in Serial-Refine) each yaw is chosen
    knowing the yaws upstream of it.

    Args:
        controlled: Layout indices of the design variables, in design-variable order.
        layout: Every turbine's position [m].
        downstream: ``downstream_sets(...)`` for the layout.
        wind_direction: Wind direction [deg] (ties upstream-first by position).

    Returns:
        Waves, upstream first; each a list of design-variable indices (positions in
        ``controlled``).
    """
    along, across = wind_frame(layout, wind_direction)
    order = sorted(
        range(len(controlled)), key=lambda v: (along[controlled[v]], across[controlled[v]], v)
    )
    wave_of: dict[int, int] = {}
    members: list[list[int]] = []
    covered: list[set[int]] = []
    for var in order:
        turbine = controlled[var]
        closed = {turbine, *downstream[turbine]}
        earliest = 1 + max(
            (wave_of[u] for u in wave_of if turbine in downstream[controlled[u]]), default=-1
        )
        w = earliest
        while w < len(members) and covered[w] & closed:
            w += 1
        if w == len(members):
            members.append([])
            covered.append(set())
        members[w].append(var)
        covered[w] |= closed
        wave_of[var] = w
    return members
