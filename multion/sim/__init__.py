"""multion.sim: the world and, in three subpackages above it, the task, the episodes and the envs.

The world (the modules directly in ``multion.sim``): scene sources (``scene``, ``procedural``,
``mesh_scene``), floors and navigation grids with geodesic fields (``floors``, ``navigation``),
sensors (``sensors``), the simulator interface and its default backend (``simulator``), the
renderers (``render/``) and top-down drawings (``viz``).

Above it, each importing only the world and the subpackages listed before it:

- ``multion.sim.episodes``: episodes, their generation and files, datasets;
- ``multion.sim.task``: the Multi-ON rules, oracle maps, auxiliary labels and the task sensors;
- ``multion.sim.envs``: the typed env config and the Gymnasium envs.

May import ``multion.core`` and ``multion.metrics`` (the task records episode statistics, the env
computes metrics at episode end); never ``multion.train``, ``multion.experiments`` or
``multion.cli``.
"""
