"""multion.experiments: sweeps, paper-style tables, learning-curve plots, episode videos and
linear probes, built on trained runs.

May import everything below it (``multion.train`` and the world); never ``multion.cli``.
"""
