"""Kinematics of the VERNE module: poses from sliders and back.

It holds the constrained forward kinematics solved on the multibody model (``closure``), its statuses
(``status``) and the working-mode rule (``working_mode``), the machine's own inverse kinematics
(``inverse``), the rod-length equations of the machine as built (``distance_equations``), the paper's
closed forms used as seeds and ground truth (``analytic``) and the sensitivity of the pose to the
geometry (``sensitivity``). ``rotations`` re-exports :mod:`verne_mb.rotations`.
"""
