"""The reachable set by forward sampling of the slider strokes.

It holds runs and chunk files (``sampling``), volume estimators and occupancy grids (``volumes``),
STL surfaces (``meshes``) and design sweeps on dask (``sweep``).
"""
