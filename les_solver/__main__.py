"""`python -m les_solver ...`: see `les_solver.cli`."""

from __future__ import annotations

import sys

from les_solver.cli import main

sys.exit(main())
