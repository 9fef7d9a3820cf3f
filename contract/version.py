"""ergorig's version: its installed metadata, whose one home is pyproject.toml."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    VERSION = version("ergorig")
except PackageNotFoundError:       # run from a checkout that was never installed
    VERSION = "0+unknown"
