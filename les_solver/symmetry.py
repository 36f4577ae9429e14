"""Mirror images in a batch: members a run need not simulate because it simulates their mirror.

A neutral ABL without Coriolis force over a flat, spanwise-periodic domain is symmetric under
the reflection y -> ly - y (v -> -v), and so are the discrete equations (the grid maps point j
to ny - j; `les_solver.physics.inflow.InflowMembers`). Reflect the run of yaw set Y on inflow
member m and you get, exactly, the run of the mirrored yaw set on the mirrored member:

* the mirrored layout puts turbine i at ``ly - y_i``; when that is the position of a turbine
  ``pi(i)`` of the same kind (i itself for a turbine on the mirror line), the layout maps onto
  itself;
* the mirrored yaw set is ``Y'[pi(i)] = -Y[i]`` (a yaw's sign flips in the mirror);
* the mirrored member of (shift c, mirror f) is (shift -c, mirror not f): the recorded planes
  and their mirror image swap.

So a batch member (Y, m) whose mirror (Y', m') the run already simulates is not simulated
again; its powers are those of (Y', m') with turbine i taking turbine ``pi(i)``'s values.
With the HF level's two members (the recorded inflow and its mirror image) this saves one
member of every set that is its own mirror image (the zero-yaw reference: 4 simulated members
become 3 for a one-set run) and both members of a set whose mirror image is in the batch.
`tests/les_turbines/test_members.py` shows the symmetry in the solver,
`tests/les_turbines/test_symmetry.py` that the reuse gives what simulating gives.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from les_solver.config import CaseConfig

_TOLERANCE = 1e-9


@dataclass(frozen=True)
class BatchPlan:
    """The batch a run simulates, and how each requested batch member follows from it.

    The requested (listed) batch member ``b = k M + m`` is yaw set k on inflow member m.

    Attributes:
        yaw: per simulated batch member, its yaw angles [deg].
        member: per simulated batch member, its inflow member.
        source: per listed batch member, the simulated member it is (or is the mirror of).
        mirrored: per listed batch member, True when it is its source reflected.
        turbines: ``pi``: per turbine, the turbine at its mirrored position.
    """

    yaw: list[list[float]]
    member: list[int]
    source: list[int]
    mirrored: list[bool]
    turbines: list[int]

    @property
    def simulated(self) -> int:
        """Batch members the run simulates."""
        return len(self.yaw)

    @property
    def listed(self) -> int:
        """Batch members the run answers for."""
        return len(self.source)

    def expand(self, values: np.ndarray) -> np.ndarray:
        """(T, simulated, N) turbine series -> (T, listed, N), turbines mapped where reflected."""
        picked = values[:, self.source]
        identity = list(range(len(self.turbines)))
        order = np.asarray([self.turbines if r else identity for r in self.mirrored])
        return np.take_along_axis(picked, order[None].astype(np.int64), axis=2)

    def expand_fields(self, fields: np.ndarray, odd: bool = False) -> np.ndarray:
        """(simulated, nx, ny) hub-height fields -> (listed, nx, ny), reflected in y where reused.

        ``odd``: the field changes sign in the mirror (v).
        """
        out = fields[self.source].copy()
        reflect = (-np.arange(fields.shape[2])) % fields.shape[2]
        for b, reused in enumerate(self.mirrored):
            if reused:
                out[b] = fields[self.source[b]][:, reflect] * (-1.0 if odd else 1.0)
        return out


def _turbine_mirror(config: CaseConfig) -> list[int] | None:
    """``pi``: the turbine at each turbine's mirrored position, or None if some has none."""
    ly = config.domain.ly
    turbines = config.turbines

    def kind(t: object) -> tuple:
        return tuple(getattr(t, name) for name in ("x", "hub_height", "diameter", "ct", "ct_prime"))

    partner = []
    for t in turbines:
        target = (ly - t.y) % ly
        found = next(
            (
                j
                for j, other in enumerate(turbines)
                if abs((other.y - target + ly / 2) % ly - ly / 2) <= _TOLERANCE * ly
                and kind(other) == kind(t)
            ),
            None,
        )
        if found is None:
            return None
        partner.append(found)
    return partner


def _member_mirror(config: CaseConfig) -> list[int] | None:
    """The member m' reflecting each member m, or None if some member has no mirror partner."""
    ny = config.grid.ny
    dy = config.domain.ly / ny
    keys = [(int(round(m.shift / dy)) % ny, m.mirror) for m in config.inflow.members]
    partner = []
    for cells, mirror in keys:
        try:
            partner.append(keys.index(((-cells) % ny, not mirror)))
        except ValueError:
            return None
    return partner


def mirror_turbines(config: CaseConfig) -> list[int] | None:
    """``pi`` where the case's answer is symmetric under the mirror, else None.

    The run of yaw set Y then gives, exactly (to round-off), the farm power of the mirrored
    yaw set ``Y'[pi(i)] = -Y[i]``, turbine i's power being turbine ``pi(i)``'s of Y': the case
    has precursor inflow whose members come in mirrored pairs and a layout that maps onto
    itself. ``result.json`` says so (``mirror_turbines``), so that a study need not run the
    mirror image of a yaw set it ran (``service.loop.repeat_of``).
    """
    if config.inflow.kind != "precursor" or not config.turbines:
        return None
    if _member_mirror(config) is None:
        return None
    return _turbine_mirror(config)


def batch_plan(
    config: CaseConfig, yaw_sets: Sequence[Sequence[float]], reuse: bool = True
) -> BatchPlan:
    """The run's batch: every (yaw set, member) simulated, or taken from one simulated earlier.

    With ``reuse`` a batch member repeats an earlier one when both are the same yaw set on the
    same member, or mirror images of each other (precursor inflow whose members come in
    mirrored pairs, on a layout that maps onto itself in the mirror). Without, or when the case
    has no such symmetry, every batch member is simulated.
    """
    n_members = len(config.inflow.members) if config.inflow.kind == "precursor" else 1
    n_members = max(n_members, 1)
    listed = [(list(map(float, angles)), m) for angles in yaw_sets for m in range(n_members)]
    identity = list(range(len(config.turbines)))
    members = turbines = None
    if reuse and config.inflow.kind == "precursor" and config.turbines:
        members, turbines = _member_mirror(config), _turbine_mirror(config)
    if members is None or turbines is None:
        return BatchPlan(
            yaw=[a for a, _ in listed],
            member=[m for _, m in listed],
            source=list(range(len(listed))),
            mirrored=[False] * len(listed),
            turbines=identity,
        )

    def same(a: Sequence[float], b: Sequence[float]) -> bool:
        return bool(np.allclose(a, b, rtol=0.0, atol=_TOLERANCE))

    yaw: list[list[float]] = []
    member: list[int] = []
    source: list[int] = []
    mirrored: list[bool] = []
    for angles, m in listed:
        image = [0.0] * len(angles)
        for i, a in enumerate(angles):
            image[turbines[i]] = -a
        found = None
        for s, (done, dm) in enumerate(zip(yaw, member, strict=True)):
            if dm == m and same(done, angles):
                found = (s, False)
                break
            if dm == members[m] and same(done, image):
                found = (s, True)
                break
        if found is None:
            yaw.append(angles)
            member.append(m)
            found = (len(yaw) - 1, False)
        source.append(found[0])
        mirrored.append(found[1])
    return BatchPlan(yaw=yaw, member=member, source=source, mirrored=mirrored, turbines=turbines)


__all__ = ["BatchPlan", "batch_plan", "mirror_turbines"]
