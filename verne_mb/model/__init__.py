"""The machine as data.

It holds the model file (``params``), the URDF and loop closures generated from it (``urdf``), and
the Pinocchio model with its closure constraints (``machine``).
"""
