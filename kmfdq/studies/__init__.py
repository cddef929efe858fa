"""Studies: one study (``study``), controllers compared and adaptation scenarios (``comparison``),
parameter grids (``grids``) and the polygon experiment (``polygon``). ``kmfdq.run`` and its siblings
are the public entry points."""
