"""verne_mb: workspace verification of the VERNE parallel module on a
Pinocchio multibody model.

Modules, in the order data flows: :mod:`~verne_mb.params` (model file),
:mod:`~verne_mb.urdf` (URDF and closures), :mod:`~verne_mb.machine`
(Pinocchio model and constraints), :mod:`~verne_mb.closure` (constrained
forward kinematics), :mod:`~verne_mb.analytic` (the paper's closed forms),
:mod:`~verne_mb.cli` (the ``verne-mb`` command).
"""

__version__ = "0.1.0"
