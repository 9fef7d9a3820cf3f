"""Discrepancy discovery: locate the mismatch between a recording and its
nominal model, name the physics the model left out, fit it, and show the fit
improve on data it did not see.  See docs/discovery.md."""

from pipeline.discovery.engine import Discovery, discover

__all__ = ["Discovery", "discover"]
