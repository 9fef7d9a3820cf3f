"""Figures for people: the analysis's (the paper's Figs. 3–5) in
:mod:`reports.analysis`, discovery's in :mod:`reports.discovery`.  Matplotlib, no
display needed; each function writes one PNG and returns its path."""
