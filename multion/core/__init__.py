"""multion.core: the ground floor — the generic ``Registry``, config helpers (``config_to_dict``,
``Registry.typed``), build helpers, plugin loading, data sharding and shared types
(``CameraSpec``).

Imports nothing of multion beyond itself; every other part may import it.
"""
