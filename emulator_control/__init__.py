"""Emulator control: the dynamic-equivalence planner (road ↔ ergometer) and,
later, the closed-loop road-load and brake control."""
