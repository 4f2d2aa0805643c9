"""Episodes: what one Multi-ON episode is and how episodes are generated (``episode``), their
MultiON json.gz files (``files``), putting a file's episodes on a scene's floors (``placement``)
and episode datasets as a config (``dataset``).

May import: ``multion.core`` and the world (``multion.sim``'s own modules).
"""
