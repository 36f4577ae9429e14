"""les_solver: a pseudo-spectral wind-farm LES in torch (the project's high fidelity).

Standalone: it imports torch, numpy, yaml and (optionally) mpi4py, never `service` or
`workers`. See `les_solver/README.md` for the numerics.
"""

from __future__ import annotations

__version__ = "0.1.0"
