"""The envs: the typed env config that builds every component (``config``) and the Gymnasium
envs over a batch of episodes (``env``).

May import: ``multion.core``, ``multion.metrics`` and everything in ``multion.sim``.
"""
