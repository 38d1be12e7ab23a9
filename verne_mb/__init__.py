"""verne_mb: workspace verification of the VERNE parallel module on a multibody model.

Subpackages, in the order data flows: :mod:`verne_mb.model` (model file, URDF,
Pinocchio model and closures) -> :mod:`verne_mb.kinematics` (constrained forward
kinematics, closed forms) -> :mod:`verne_mb.verdict` (every constraint of a pose)
-> :mod:`verne_mb.workspace` (forward sampling, volumes, meshes, sweeps) ->
:mod:`verne_mb.report` (comparison with the geometric method, viewer, the HTML
report); :mod:`verne_mb.geometric` (the paper's method) stands beside them and
reads the model file only. :mod:`verne_mb.cli` is the ``verne-mb`` command.
"""

__version__ = "0.1.0"
