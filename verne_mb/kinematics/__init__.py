"""Kinematics of the VERNE module.

It holds the constrained forward kinematics solved on the multibody model (``closure``), the paper's
closed forms used as seeds and ground truth (``analytic``) and rotation conventions (``rotations``).
"""
