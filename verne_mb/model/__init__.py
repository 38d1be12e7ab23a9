"""The machine as data.

It holds the model file (``params``), what each symbol means (``symbols``), each body's shape and inertia
(``bodies``), the URDF and loop closures generated from it (``urdf``), the MuJoCo model (``mjcf``), the
Pinocchio model with its closure constraints (``machine``) and the 48 geometric parameters with the
tolerance file (``tolerances``).
"""
