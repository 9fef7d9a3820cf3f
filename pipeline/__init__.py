"""Pure signal processing and science for ergorig.

Everything here is a pure function of arrays with SI units (angles in radians
unless a name says ``_deg``).  Nothing in this package opens a bus, a network
session or writes files; the only I/O is *reading* recordings
(:mod:`pipeline.recording`).
"""
