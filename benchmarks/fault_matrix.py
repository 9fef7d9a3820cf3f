"""``python -m benchmarks.fault_matrix``: runs :mod:`ergorig.fault_matrix` (its docstring says what)."""

from __future__ import annotations

import sys

from ergorig.fault_matrix import main

if __name__ == "__main__":
    sys.exit(main())
