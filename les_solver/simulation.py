"""`Simulation`: the LES time loop behind one object.

The prognostic state is the horizontal transform of the velocity, (B, nx, ny//2+1, nz) complex
for u, v (centres) and w (faces). Each Runge-Kutta stage builds the momentum fluxes in
physical space (advection in divergence form + SGS/viscous stresses + wall stress), transforms
them together with the body forces, takes their divergence spectrally in x, y and by staggered
differences in z, advances, dealiases and projects. See `les_solver/README.md`.

On several ranks each one advances its z-slab (`les_solver.parallel`): the vertical stencils
take one-plane halos from the neighbours, the pressure solve transposes to whole columns,
the discs' u_d and the stability check reduce over the ranks, and the wall model's sample
cell reaches the bottom rank wherever it lies.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

import les_solver
from les_solver.config import CaseConfig
from les_solver.grid import Grid
from les_solver.operators import HorizontalSpectral, c2f, ddz_c2f, ddz_f2c, f2c
from les_solver.parallel import split_cells
from les_solver.physics.base import FlowState, ForcingTerm
from les_solver.physics.forcing import MeanPressureGradient
from les_solver.physics.inflow import (
    Fringe,
    InflowMembers,
    InflowTarget,
    PlaneSequence,
    ShiftedPeriodicFringe,
    UniformTarget,
)
from les_solver.physics.sgs import make_sgs
from les_solver.physics.wall import make_wall
from les_solver.pressure import PressureProjection
from les_solver.time_stepping import SCHEMES


class SimulationError(RuntimeError):
    """A run that cannot go on (non-finite values, CFL above the limit)."""


def grid_from_config(
    config: CaseConfig,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float64,
    comm: Any = None,
) -> Grid:
    """The grid of a case: this rank's z-slab of it when `comm` has several ranks.

    Raises:
        ValueError: when the ranks of `comm` cannot share the grid (too few z cells per rank).
    """
    d, g = config.domain, config.grid
    return Grid(
        nx=g.nx,
        ny=g.ny,
        nz=g.nz,
        lx=d.lx,
        ly=d.ly,
        lz=d.lz,
        device=torch.device(device),
        dtype=dtype,
        comm=comm,
    )


class Simulation:
    """An LES run of one case.

    Besides `forcings` (e.g. turbines), the simulation adds the forcings its config asks for:
    the mean pressure gradient (`config.pressure_gradient`) and, for uniform or precursor
    inflow, the fringe region (appended last, after the caller's forcings).

    Args:
        config: the case.
        forcings: extra body forces, evaluated in order at every stage.
        device: torch device.
        dtype: float64 (validation) or float32 (speed).
        comm: the ranks that share the run, one z-slab each (an mpi4py communicator); None:
            one rank. Forcings with a grid (the turbines) must be built on this rank's grid,
            `grid_from_config(config, comm=comm)`.
        batch: number of independent flows B advanced together (e.g. yaw sets).
        inflow_target: target of the fringe; by default from `config.inflow` (for "precursor"
            the cached precursor planes, see `les_solver.precursor`).
        initial: initial physical velocities (u, v, w) broadcastable to (B, nx, ny, nz);
            by default uniform `inflow.speed` (uniform inflow), the precursor's field
            (precursor inflow) or a perturbed log law (periodic ABL).
        check_every: with a fixed time step, the velocity's CFL number and finiteness are
            checked at step 0 and every `check_every` steps after (and by `check()`), from a
            running maximum kept on the device: a check reads a value back to the host, and
            that must not happen at every step on a GPU. A CFL-adaptive step checks every step.
        member_index: for precursor inflow, the inflow member (`config.inflow.members`) of
            each of the B flows; by default member ``b % M`` (every yaw set on every member,
            B a multiple of M). A batch that leaves out mirror images (`les_solver.symmetry`)
            lists its own.
    """

    def __init__(
        self,
        config: CaseConfig,
        forcings: Sequence[ForcingTerm] = (),
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype = torch.float64,
        comm: Any = None,
        batch: int = 1,
        inflow_target: InflowTarget | None = None,
        initial: tuple[Tensor, Tensor, Tensor] | None = None,
        check_every: int = 10,
        member_index: Sequence[int] | None = None,
    ) -> None:
        if batch < 1:
            raise ValueError(f"batch must be >= 1, got {batch}")
        if check_every < 1:
            raise ValueError(f"check_every must be >= 1 step, got {check_every}")
        self.config = config
        self.batch = batch
        if member_index is not None:
            member_index = [int(m) for m in member_index]
            if len(member_index) != batch:
                raise ValueError(
                    f"member_index has {len(member_index)} entries for a batch of {batch}"
                )
        self.member_index = member_index
        self.check_every = check_every
        self.grid = grid = grid_from_config(config, device=device, dtype=dtype, comm=comm)
        self.comm = grid.comm
        for forcing in forcings:
            forcing_grid = getattr(forcing, "grid", None)
            if forcing_grid is not None and (
                forcing_grid.shape != grid.shape or forcing_grid.k_start != grid.k_start
            ):
                raise ValueError(
                    f"{type(forcing).__name__} was built on a grid of shape "
                    f"{forcing_grid.shape} from z cell {forcing_grid.k_start}, this rank's slab "
                    f"is {grid.shape} from z cell {grid.k_start}: build it on "
                    "grid_from_config(config, comm=comm)"
                )
        self.spectral = HorizontalSpectral(grid)
        self.projection = PressureProjection(grid, self.spectral)
        self.scheme = SCHEMES[config.time.scheme]
        physics = config.physics
        self.sgs = make_sgs(grid, physics)
        self.wall = make_wall(grid, physics)
        self.nu = physics.nu
        self.forcings: list[ForcingTerm] = list(forcings)
        self._caller_forcings = len(self.forcings)
        if config.pressure_gradient:
            self.forcings.append(MeanPressureGradient(physics))
        self.precursor_initial: tuple[Tensor, Tensor, Tensor] | None = None
        self.precursor_key: str | None = None
        self.precursor_digest: str | None = None  # precursor.record_digest of its content
        if config.inflow.kind != "periodic":
            if inflow_target is None:
                inflow_target = self._default_target()
            self.forcings.append(Fringe(grid, config.inflow, inflow_target))
        elif config.inflow.shift:
            self.forcings.append(ShiftedPeriodicFringe(grid, config.inflow))
        self.inflow_target = inflow_target
        self.t = 0.0
        self.steps = 0
        self.dt = config.time.dt if config.time.dt is not None else float("nan")
        self.cfl = 0.0
        self._peak_rate: Tensor | None = None  # max of |u|/dx + |v|/dy + |w|/dz since a check
        self._checked_step = 0
        # the rank whose slab holds the wall model's sample cell (0 unless slabs are thin)
        self._sample_on_bottom = self.wall.sample_index < split_cells(grid.nz, self.comm.size)[0][1]
        self._uh, self._vh, self._wh = self._initial_state(initial)
        self._physical: tuple[Tensor, Tensor, Tensor] | None = None

    # ----------------------------------------------------------------- set-up
    def _default_target(self) -> InflowTarget:
        inflow = self.config.inflow
        if inflow.kind == "uniform":
            return UniformTarget(self.grid, inflow.speed)
        from les_solver.precursor import ensure_precursor, record_digest

        record = ensure_precursor(
            self.config, device=self.grid.device, dtype=self.grid.dtype, comm=self.comm
        )
        self.precursor_key = record.key
        self.precursor_digest = record_digest(record)
        members = InflowMembers(self.grid, inflow.members)
        index = self.member_index
        if index is None:
            if self.batch % members.count:
                raise ValueError(
                    f"batch {self.batch} is not a multiple of the {members.count} inflow "
                    "members (inflow.members): every yaw set runs on every member"
                )
            index = [b % members.count for b in range(self.batch)]
        initial = record.initial_field(self.grid)
        if not members.identity:  # each member starts from its own image of the field
            field = members.apply(torch.cat(initial), y_dim=2)
            field = field.index_select(0, torch.as_tensor(index, device=field.device))
            initial = (field[:, 0], field[:, 1], field[:, 2])
        self.precursor_initial = initial
        return PlaneSequence(
            record.times, record.planes, self.grid, members=members, member_index=index
        )

    def _initial_state(
        self, initial: tuple[Tensor, Tensor, Tensor] | None
    ) -> tuple[Tensor, Tensor, Tensor]:
        g = self.grid
        if initial is None and self.precursor_initial is not None:
            initial = self.precursor_initial
        if initial is None:
            initial = self._default_initial()
        shape = (self.batch, *g.shape)
        u, v, w = (
            g.local_z(torch.as_tensor(f, dtype=g.dtype, device=g.device)).expand(shape)
            for f in initial
        )
        w = w.clone()
        if g.is_bottom:
            w[..., 0] = 0.0
        sp = self.spectral
        return self.projection.project(sp.forward(u), sp.forward(v), sp.forward(w))

    def _default_initial(self) -> tuple[Tensor, Tensor, Tensor]:
        g, physics = self.grid, self.config.physics
        if self.config.inflow.kind != "periodic":
            return (
                torch.full((1, 1, 1, 1), self.config.inflow.speed),
                torch.zeros(1),
                torch.zeros(1),
            )
        return log_law_initial(g, physics, seed=self.config.inflow.precursor.seed, batch=self.batch)

    # ----------------------------------------------------------------- state
    @property
    def state(self) -> FlowState:
        """The physical-space velocity and the grid at the current time."""
        u, v, w = self._velocity()
        return FlowState(u=u, v=v, w=w, grid=self.grid, t=self.t)

    def _velocity(self) -> tuple[Tensor, Tensor, Tensor]:
        if self._physical is None:
            stacked = self.spectral.inverse(
                self.spectral.stack((self._uh, self._vh, self._wh), spectral=True)
            )
            self._physical = (stacked[0], stacked[1], stacked[2])
        return self._physical

    def spectral_state(self) -> tuple[Tensor, Tensor, Tensor]:
        """Transforms (uh, vh, wh) of the velocity, each (B, nx, ny//2+1, nz)."""
        return self._uh, self._vh, self._wh

    def divergence(self) -> Tensor:
        """Discrete divergence of the current velocity [1/s] at the centres, (B, nx, ny, nz)."""
        return self.spectral.inverse(self.projection.divergence(self._uh, self._vh, self._wh))

    # ----------------------------------------------------------------- right-hand side
    def _rhs(
        self, hat: tuple[Tensor, Tensor, Tensor], u: Tensor, v: Tensor, w: Tensor, t: float
    ) -> tuple[Tensor, Tensor, Tensor]:
        """Momentum tendencies (transforms, not yet dealiased) from the velocity at time t.

        The physical-space terms (six momentum fluxes and, unless they are uniform in x and y,
        three body forces) are written into one z-outer buffer and transformed together;
        fluxes and stresses are accumulated in place to keep the passes over memory few.
        """
        sp, dz, comm = self.spectral, self.grid.dz, self.comm
        edges = self._edges(u, v, w)
        u_below, v_below, w_above = edges
        fx, fy, fz = self._forcing(u, v, w, t)
        # forces uniform in x and y (the pressure gradient alone, as in a precursor) only
        # touch the mean mode: add them there instead of transforming them
        uniform = all(f.shape[-3] == 1 and f.shape[-2] == 1 for f in (fx, fy, fz))
        physical = sp.empty(6 if uniform else 9, u.shape, spectral=False)
        f_uu, f_uv, f_vv, f_uw, f_vw, f_ww = physical[:6].unbind(0)
        torch.mul(u, u, out=f_uu)
        torch.mul(u, v, out=f_uv)
        torch.mul(v, v, out=f_vv)
        torch.mul(c2f(u, u_below), w, out=f_uw)
        torch.mul(c2f(v, v_below), w, out=f_vw)
        w_centre = f2c(w, w_above)
        torch.mul(w_centre, w_centre, out=f_ww)
        viscosity = self._eddy_viscosity(hat, u, v, w, edges)
        if viscosity is not None:
            nu_c, nu_f, (s11, s22, s12, s33, s13, s23) = viscosity
            f_uu.addcmul_(nu_c, s11, value=-2.0)
            f_vv.addcmul_(nu_c, s22, value=-2.0)
            f_uv.addcmul_(nu_c, s12, value=-2.0)
            f_ww.addcmul_(nu_c, s33, value=-2.0)
            f_uw.addcmul_(nu_f, s13, value=-2.0)
            f_vw.addcmul_(nu_f, s23, value=-2.0)
        # the wall face carries the wall model's stress (w = 0 there: no advective flux)
        wall_stress = self._wall_stress(u, v)
        if wall_stress is not None:
            f_uw[..., 0], f_vw[..., 0] = wall_stress
        if not uniform:
            for target, force in zip(physical[6:].unbind(0), (fx, fy, fz), strict=True):
                target.copy_(force)
        hats = sp.forward(physical).unbind(0)
        uu, uv, vv, uw, vw, ww = hats[:6]
        (ww_below,), (uw_top, vw_top) = comm.exchange((ww,), (uw, vw))
        dz_uw, dz_vw = ddz_f2c(uw, dz, uw_top), ddz_f2c(vw, dz, vw_top)
        dz_ww = ddz_c2f(ww, dz, ww_below)
        if uniform:
            n_u, n_v, n_w = dz_uw.neg_(), dz_vw.neg_(), dz_ww.neg_()
            modes = self.grid.nx * self.grid.ny  # the unnormalised transform of a constant
            for n, force in zip((n_u, n_v, n_w), (fx, fy, fz), strict=True):
                n[..., 0, 0, :] += modes * force[..., 0, 0, :]
            n_u.addcmul_(sp.ikx, uu, value=-1).addcmul_(sp.iky, uv, value=-1)
            n_v.addcmul_(sp.ikx, uv, value=-1).addcmul_(sp.iky, vv, value=-1)
            n_w.addcmul_(sp.ikx, uw, value=-1).addcmul_(sp.iky, vw, value=-1)
        else:
            n_u, n_v, n_w = hats[6:]
            n_u.sub_(dz_uw).addcmul_(sp.ikx, uu, value=-1)
            n_u.addcmul_(sp.iky, uv, value=-1)
            n_v.sub_(dz_vw).addcmul_(sp.ikx, uv, value=-1)
            n_v.addcmul_(sp.iky, vv, value=-1)
            n_w.sub_(dz_ww).addcmul_(sp.ikx, uw, value=-1)
            n_w.addcmul_(sp.iky, vw, value=-1)
        if self.grid.is_bottom:
            n_w[..., 0] = 0.0  # w stays zero at the wall
        return n_u, n_v, n_w

    def _edges(
        self, u: Tensor, v: Tensor, w: Tensor
    ) -> tuple[Tensor | None, Tensor | None, Tensor | None]:
        """The halo planes of the velocity: u, v below the slab's first face, w above its
        last centre (None at the wall and the top)."""
        (u_below, v_below), (w_above,) = self.comm.exchange((u, v), (w,))
        return u_below, v_below, w_above

    def _wall_stress(self, u: Tensor, v: Tensor) -> tuple[Tensor, Tensor] | None:
        """The wall model's stress at the wall face on the bottom rank (None on the others),
        from the sample cell, which a thin bottom slab gets from the rank that holds it."""
        k, g = self.wall.sample_index, self.grid
        if self._sample_on_bottom:
            return self.wall(u[..., k], v[..., k]) if g.is_bottom else None
        u_s = self.comm.levels(u, [k], g.k_start)[0]
        v_s = self.comm.levels(v, [k], g.k_start)[0]
        return self.wall(u_s, v_s) if g.is_bottom else None

    def _eddy_viscosity(
        self,
        hat: tuple[Tensor, Tensor, Tensor],
        u: Tensor,
        v: Tensor,
        w: Tensor,
        edges: tuple[Tensor | None, Tensor | None, Tensor | None],
    ) -> tuple[Tensor, Tensor, tuple[Tensor, ...]] | None:
        """Total viscosity nu + nu_t [m^2/s] at centres and faces and the strain rates.

        Returns None for an inviscid case without SGS model, else (nu_c, nu_f, strain) with
        nu_c (B, nx, ny, nz) at the centres (or (1, 1, 1, 1) when uniform), nu_f at the faces,
        and strain = (S11, S22, S12, S33, S13, S23) from `_strain`. The stress is
        tau_ij = -2 nu S_ij.
        """
        if self.sgs is None and self.nu == 0:
            return None
        strain = self._strain(hat, u, v, w, edges)
        s11, s22, s12, s33, s13, s23 = strain
        if self.sgs is None:
            nu = torch.full((1, 1, 1, 1), self.nu, dtype=u.dtype, device=u.device)
            return nu, nu, strain
        # |S|^2 = 2 S_ij S_ij; the shear terms live on faces: square there, average to centres;
        # the wall face has no resolved gradient, it takes the first face's value
        shear = s13 * s13
        shear.addcmul_(s23, s23)
        if self.grid.is_bottom:
            shear[..., 0] = shear[..., 1]
        (shear_above,) = self.comm.above(shear)
        magnitude = s11 * s11
        magnitude.addcmul_(s22, s22).addcmul_(s33, s33).mul_(2.0)
        magnitude.addcmul_(s12, s12, value=4.0).add_(f2c(shear, shear_above), alpha=4.0).sqrt_()
        nu_c = self.sgs(magnitude)
        if self.nu:
            nu_c.add_(self.nu)
        (nu_below,) = self.comm.below(nu_c)
        return nu_c, c2f(nu_c, nu_below), strain

    def _strain(
        self,
        hat: tuple[Tensor, Tensor, Tensor],
        u: Tensor,
        v: Tensor,
        w: Tensor,
        edges: tuple[Tensor | None, Tensor | None, Tensor | None],
    ) -> tuple[Tensor, ...]:
        """Strain-rate components [1/s]: S11, S22, S12, S33 at the centres, S13, S23 at faces."""
        sp, dz = self.spectral, self.grid.dz
        uh, vh, wh = hat
        grads = sp.inverse(
            sp.stack(
                (sp.ddx(uh), sp.ddy(vh), 0.5 * (sp.ddy(uh) + sp.ddx(vh)), sp.ddx(wh), sp.ddy(wh)),
                spectral=True,
            )
        )
        s11, s22, s12, dwdx, dwdy = grads.unbind(0)
        u_below, v_below, w_above = edges
        s33 = ddz_f2c(w, dz, w_above)
        s13 = 0.5 * (ddz_c2f(u, dz, u_below) + dwdx)
        s23 = 0.5 * (ddz_c2f(v, dz, v_below) + dwdy)
        return s11, s22, s12, s33, s13, s23

    def sgs_shear_stress(self) -> tuple[Tensor, Tensor]:
        """Modelled shear stresses (tau_xz, tau_yz) [m^2/s^2] at the faces, (B, nx, ny, nz).

        SGS + viscous stress on the interior faces, the wall model's stress on the wall face;
        zeros where the case is inviscid (then only the wall face is non-zero).
        """
        u, v, w = self._velocity()
        edges = self._edges(u, v, w)
        viscosity = self._eddy_viscosity((self._uh, self._vh, self._wh), u, v, w, edges)
        if viscosity is None:
            t13, t23 = torch.zeros_like(u), torch.zeros_like(v)
        else:
            nu_f, strain = viscosity[1], viscosity[2]
            t13, t23 = -2.0 * nu_f * strain[4], -2.0 * nu_f * strain[5]
        wall_stress = self._wall_stress(u, v)
        if wall_stress is not None:
            t13[..., 0], t23[..., 0] = wall_stress
        return t13, t23

    def _forcing(self, u: Tensor, v: Tensor, w: Tensor, t: float) -> tuple[Tensor, Tensor, Tensor]:
        state = FlowState(u=u, v=v, w=w, grid=self.grid, t=t)
        zero = torch.zeros((1, 1, 1, 1), dtype=u.dtype, device=u.device)
        fx, fy, fz = zero, zero, zero
        for forcing in self.forcings:
            ax, ay, az = forcing(state, t)
            fx, fy, fz = fx + ax, fy + ay, fz + az
        return fx, fy, fz

    # ----------------------------------------------------------------- time loop
    def _time_step(self, u: Tensor, v: Tensor, w: Tensor) -> float:
        g = self.grid
        rate = (u.abs() / g.dx + v.abs() / g.dy + w.abs() / g.dz).amax()
        time = self.config.time
        if time.dt is None:  # the step follows the velocity: read it now (a host sync)
            peak = float(self.comm.max(rate))
            if peak == 0.0:
                raise SimulationError("time.cfl needs a non-zero velocity; give time.dt instead")
            dt = time.cfl / peak if math.isfinite(peak) else float("nan")
            self._check_rate(peak, dt)
            return dt
        # NaN propagates through the running maximum, so the deferred check still sees it
        self._peak_rate = rate if self._peak_rate is None else torch.maximum(self._peak_rate, rate)
        if self.steps % self.check_every == 0:
            self.check()
        return time.dt

    def check(self) -> None:
        """Raise `SimulationError` if the velocity of any step since the last check was
        non-finite or above `time.max_cfl` (one value read back from the device, and a
        maximum over the ranks)."""
        if self._peak_rate is None:
            return
        peak = float(self.comm.max(self._peak_rate))
        self._peak_rate = None
        self._check_rate(peak, self.config.time.dt)
        self._checked_step = self.steps

    def _check_rate(self, rate: float, dt: float) -> None:
        since = (
            f" (the largest since step {self._checked_step})"
            if self.steps > self._checked_step + 1
            else ""
        )
        if not math.isfinite(rate):
            raise SimulationError(
                f"non-finite velocity at t = {self.t:.3f} s, step {self.steps}{since}: the run "
                "diverged (reduce time.dt or time.cfl, or refine the grid)"
            )
        self.cfl = rate * dt
        if self.cfl > self.config.time.max_cfl:
            raise SimulationError(
                f"CFL number {self.cfl:.3f} exceeds time.max_cfl = {self.config.time.max_cfl} "
                f"at t = {self.t:.3f} s, step {self.steps}{since} (dt = {dt} s); reduce time.dt"
            )

    def step(self) -> None:
        """Advance one time step (all stages of the scheme)."""
        u, v, w = self._velocity()
        dt = self._time_step(u, v, w)
        sp = self.spectral
        uh, vh, wh = self._uh, self._vh, self._wh
        previous: tuple[Tensor, Tensor, Tensor] | None = None
        t0 = self.t
        for gamma, zeta, c in zip(self.scheme.gamma, self.scheme.zeta, self.scheme.c, strict=True):
            rhs = self._rhs((uh, vh, wh), u, v, w, t0 + c * dt)
            uh, vh, wh = (
                torch.add(x, r, alpha=dt * gamma) for x, r in zip((uh, vh, wh), rhs, strict=True)
            )
            if previous is not None:
                for x, p in zip((uh, vh, wh), previous, strict=True):
                    x.add_(p, alpha=dt * zeta)
            uh, vh, wh = self.projection.project(uh, vh, wh)
            previous = rhs
            stacked = sp.inverse(sp.stack((uh, vh, wh), spectral=True))
            u, v, w = stacked.unbind(0)
        self._uh, self._vh, self._wh = uh, vh, wh
        self._physical = (u, v, w)
        self.t = t0 + dt
        self.dt = dt
        self.steps += 1

    def run(
        self, t_end: float, callback: Callable[[Simulation], bool | None] | None = None
    ) -> None:
        """Step until the simulated time reaches `t_end` [s]; `callback(self)` after each step.

        With a fixed dt the loop stops at the first step that reaches t_end within 1e-9 dt.
        A callback that returns True ends the run there (e.g. averaging that has converged).
        """
        while self.t < t_end - 1e-9 * (self.dt if math.isfinite(self.dt) else 1.0):
            self.step()
            if callback is not None and callback(self):
                break
        self.check()

    # ----------------------------------------------------------------- checkpoints
    def checkpoint(self, path: str | Path) -> Path:
        """Write the state needed for a bitwise-identical continuation to `path` (torch file).

        The file holds the whole field whatever the number of ranks (rank 0 gathers the slabs
        and writes it), so a run can go on with another number of ranks. Every rank calls it.
        """
        path = Path(path)
        uh, vh, wh = (self.comm.gather_z(f) for f in (self._uh, self._vh, self._wh))
        if self.comm.rank != 0:
            self.comm.barrier()
            return path
        assert uh is not None and vh is not None and wh is not None
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {
            "version": les_solver.__version__,
            "config": self.config.to_dict(),
            "batch": self.batch,
            "member_index": self.member_index,
            "dtype": str(self.grid.dtype),
            "t": self.t,
            "steps": self.steps,
            "dt": self.dt,
            "uh": uh.cpu(),
            "vh": vh.cpu(),
            "wh": wh.cpu(),
            # forcings with state of their own (e.g. the turbines' u_d filter) save it too
            "forcings": [
                f.state_dict() if hasattr(f, "state_dict") else None
                for f in self.forcings[: self._caller_forcings]
            ],
        }
        tmp = path.with_suffix(path.suffix + ".tmp")
        torch.save(payload, tmp)
        tmp.replace(path)
        self.comm.barrier()
        return path

    @classmethod
    def restart(
        cls,
        path: str | Path,
        forcings: Sequence[ForcingTerm] = (),
        *,
        device: torch.device | str = "cpu",
        dtype: torch.dtype | None = None,
        comm: Any = None,
        inflow_target: InflowTarget | None = None,
    ) -> Simulation:
        """Continue a run from `checkpoint(path)`.

        The config comes from the checkpoint; `forcings` must be the same kinds, in the same
        order, as the checkpointed run's: those with `load_state_dict` get their saved state.
        Any number of ranks (`comm`) may continue it: each reads its slab of the whole field.
        """
        payload = torch.load(Path(path), map_location="cpu", weights_only=True)
        config = CaseConfig.from_dict(payload["config"])
        saved_dtype = getattr(torch, payload["dtype"].removeprefix("torch."))
        sim = cls(
            config,
            forcings,
            device=device,
            dtype=dtype or saved_dtype,
            comm=comm,
            batch=payload["batch"],
            inflow_target=inflow_target,
            initial=(torch.zeros(1), torch.zeros(1), torch.zeros(1)),
            member_index=payload.get("member_index"),
        )
        complex_dtype = sim.spectral.complex_dtype
        sim._uh, sim._vh, sim._wh = (
            sim.grid.local_z(payload[k]).to(device=sim.grid.device, dtype=complex_dtype)
            for k in ("uh", "vh", "wh")
        )
        sim._physical = None
        sim.t, sim.steps, sim.dt = payload["t"], payload["steps"], payload["dt"]
        saved = payload.get("forcings", [])
        if len(saved) != len(forcings):
            raise ValueError(
                f"checkpoint {path} was written with {len(saved)} caller forcings, "
                f"restart got {len(forcings)}; pass the same forcings in the same order"
            )
        for forcing, state in zip(forcings, saved, strict=True):
            if state is not None:
                forcing.load_state_dict(state)  # type: ignore[attr-defined]
        return sim


def log_law_initial(
    grid: Grid, physics: Any, *, seed: int, batch: int = 1, amplitude: float = 6.0
) -> tuple[Tensor, Tensor, Tensor]:
    """A log-law mean profile with seeded random perturbations in the lower half.

    Returns physical (u, v, w) of the whole grid, each (batch, nx, ny, nz) (so every number of
    ranks starts from the same flow; `Simulation` keeps its slab); white-noise perturbations
    of rms
    `amplitude` times u*, tapered to zero at z = delta/2. Dealiasing and the projection remove
    more than half of that noise and the SGS model damps the grid scales at once, so the
    default is large: with 1 u* the resolved turbulence of a coarse ABL dies out and the flow
    relaminarises; with 6 u* it survives and develops (bench/les_abl_validation.py).
    """
    generator = torch.Generator(device="cpu").manual_seed(seed)
    zc = ((torch.arange(grid.nz, dtype=grid.dtype) + 0.5) * grid.dz).to(torch.float64)
    profile = (
        physics.ustar / physics.kappa * torch.log(torch.clamp(zc, max=physics.delta) / physics.z0)
    )
    taper = torch.clamp(1.0 - zc / (0.5 * physics.delta), min=0.0)
    shape = (batch, *grid.global_shape)
    noise = [torch.randn(shape, generator=generator, dtype=torch.float64) for _ in range(3)]
    scale = amplitude * physics.ustar * taper.view(1, 1, 1, -1)
    u = profile.view(1, 1, 1, -1) + scale * noise[0]
    v = scale * noise[1]
    w = scale * noise[2]
    return tuple(f.to(device=grid.device, dtype=grid.dtype) for f in (u, v, w))  # type: ignore[return-value]
