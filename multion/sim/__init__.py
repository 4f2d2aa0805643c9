"""multion.sim: the world — scene sources (procedural apartments, mesh files), navigation grids
and geodesic fields, the simulator and renderers (``sim/render``), sensors, the Multi-ON task,
oracle maps and labels, episodes and their files, the typed env config and the Gymnasium envs.

May import ``multion.core`` and ``multion.metrics`` (the env computes metrics at episode end);
never ``multion.train``, ``multion.experiments`` or ``multion.cli``.
"""
