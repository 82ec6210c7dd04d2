"""Pictures: arena maps (``maps``), learning curves (``plots``), replay videos (``playback``,
``views``) and mesh export (``mesh``)."""
