"""The engine's passes, in the order :func:`pipeline.discovery.engine.discover` runs them."""
