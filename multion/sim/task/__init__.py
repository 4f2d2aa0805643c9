"""The task: the Multi-ON rules, reward and goal advancement (``multi_on``), the oracle top-down
maps (``oracle``, its kernels in ``oracle_kernels``), the auxiliary-loss labels (``labels``) and
the task-level sensors that read them (``sensors``).

May import: ``multion.core``, ``multion.metrics``, the world and ``multion.sim.episodes``.
"""
