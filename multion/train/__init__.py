"""multion.train: the PPO trainer, rollout storage, the evaluation loop, the data-parallel launch
mode and tracking (mlflow).

May import ``multion.core``, ``multion.sim``, ``multion.agents``, ``multion.losses`` and
``multion.metrics``; never ``multion.experiments`` or ``multion.cli``.
"""
