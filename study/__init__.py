"""The study service: protocols, sessions of trials, and the study's analysis and report.

Beside ``calibration`` and ``emulator_control``; the CLI (``ergorig session``,
``ergorig study``) only composes it with a rig (:mod:`rig.trials`).
"""
