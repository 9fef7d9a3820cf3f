"""``python -m benchmarks.fault_soak``: runs :mod:`ergorig.fault_soak` (its docstring says what)."""

from __future__ import annotations

import sys

from ergorig.fault_soak import main

if __name__ == "__main__":
    sys.exit(main())
