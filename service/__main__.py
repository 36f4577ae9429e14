"""``python -m service``: the same entry point as the ``mfbo`` command."""

from __future__ import annotations

import sys

from service.cli import main

sys.exit(main())
