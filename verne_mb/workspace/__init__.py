"""The reachable set by forward sampling of the slider strokes.

It holds the sampling plan (``plan``), runs and chunk files (``sampling``), volume estimators and occupancy
grids (``volumes``), the boundary correction (``boundary``), STL surfaces (``meshes``), the usable machining
volume (``usable``), the pose errors of a machine as built (``pose_error``) and design sweeps on dask
(``sweep``).
"""
