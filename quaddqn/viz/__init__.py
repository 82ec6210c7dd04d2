"""Pictures: arena maps (``maps``), learning curves (``plots``), replay videos (``playback``,
``views``), mesh export (``mesh``) and the 3D replay page (``web``, its data ``webdata``)."""
