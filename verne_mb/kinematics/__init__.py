"""Kinematics of the VERNE module: poses from sliders and back.

It holds the machine assembled (``closure``, which also names the solves below), the constrained
forward kinematics solved on the multibody model (``forward``), branches followed along paths
(``continuation``), starting configurations (``seeds``), the home branch on a grid for sampling
(``assembly_map``), the one Newton (``newton``), the statuses (``status``) and the working-mode rule
(``working_mode``), the strokes of a point checked on the model (``strokes``), the machine's own inverse kinematics
(``inverse``), the rod-length equations of the machine as built (``distance_equations``), the paper's
closed forms used as seeds and ground truth (``analytic``) and the sensitivity of the pose to the
geometry (``sensitivity``). ``rotations`` re-exports :mod:`verne_mb.rotations`.
"""
