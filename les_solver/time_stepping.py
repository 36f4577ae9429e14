"""Time steppers as plain data: registered low-storage Runge-Kutta schemes.

A scheme advances du/dt = N(u) in stages
    u_{k+1} = u_k + dt (gamma_k N(u_k) + zeta_k N(u_{k-1})),   then project u_{k+1},
at stage times t + c_k dt. Only the right-hand side of the previous stage is kept.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, kw_only=True)
class RungeKuttaScheme:
    """Coefficients of a low-storage (gamma, zeta) Runge-Kutta scheme.

    Attributes:
        name: registry name.
        gamma: weight of the current stage's right-hand side, one per stage.
        zeta: weight of the previous stage's right-hand side (zeta[0] = 0).
        order: formal order of accuracy.
    """

    name: str
    gamma: tuple[float, ...]
    zeta: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        """Number of stages."""
        return len(self.gamma)

    @property
    def c(self) -> tuple[float, ...]:
        """Stage start times as fractions of dt."""
        times, acc = [], 0.0
        for g, z in zip(self.gamma, self.zeta, strict=True):
            times.append(acc)
            acc += g + z
        return tuple(times)


SCHEMES: dict[str, RungeKuttaScheme] = {}


def register(scheme: RungeKuttaScheme) -> RungeKuttaScheme:
    """Add a scheme to `SCHEMES` under its name."""
    SCHEMES[scheme.name] = scheme
    return scheme


# Wray's third-order, three-stage low-storage scheme.
register(
    RungeKuttaScheme(
        name="rk3",
        gamma=(8.0 / 15.0, 5.0 / 12.0, 3.0 / 4.0),
        zeta=(0.0, -17.0 / 60.0, -5.0 / 12.0),
        order=3,
    )
)
# Forward Euler: one stage, cheapest, only for tests of the stage machinery.
register(RungeKuttaScheme(name="euler", gamma=(1.0,), zeta=(0.0,), order=1))
