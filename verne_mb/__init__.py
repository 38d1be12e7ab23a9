"""verne_mb: workspace verification of the VERNE parallel module on a multibody model.

Subpackages, in the order data flows: :mod:`verne_mb.model` (model file, URDF,
Pinocchio model and closures) -> :mod:`verne_mb.kinematics` (constrained forward
kinematics, closed forms) -> :mod:`verne_mb.verdict` (every constraint of a pose)
-> :mod:`verne_mb.workspace` (forward sampling, volumes, meshes, sweeps) ->
:mod:`verne_mb.report` (comparison with the geometric method, viewer, the HTML
report); :mod:`verne_mb.geometric` (the paper's method) stands beside them and
reads the model file only. :mod:`verne_mb.cli` is the ``verne-mb`` command.

:func:`load` hands out the machine the way robot description packages hand
out their robots: the Pinocchio model, its loop closures and its geometry
models in one call. Importing :mod:`verne_mb` loads nothing else.
"""

from __future__ import annotations

from typing import Any, NamedTuple

__version__ = "0.1.0"


class Robot(NamedTuple):
    """What :func:`load` returns. Units: metres, radians; the machine's frame, z down.

    Attributes:
        model: the ``pinocchio.Model`` of the open tree (nq 22, nv 21).
        constraints: the six loop closures, ``pinocchio.PointAnchorConstraintModel``
            (rod tip ``rod{ij}_tip`` on platform joint ``B{ij}``), in the order of
            the closures file.
        collision_model: the ``pinocchio.GeometryModel`` of coal shapes read from
            the URDF's collision elements, one object per model-file body
            (a rod's cylinder and end spheres as one capsule), with the model
            file's collision pairs.
        visual_model: the ``pinocchio.GeometryModel`` of the URDF's visual elements.
        q0: the home configuration (the closures hold there).
        machine: the :class:`verne_mb.model.machine.Machine` (sliders' indices,
            closure residuals), for verne_mb's own solvers.
    """

    model: Any
    constraints: list
    collision_model: Any
    visual_model: Any
    q0: Any
    machine: Any


def load(model_file=None, tool_mm: float = 0.0) -> Robot:
    """The machine of a model file, with its closures and geometry, in one call.

    Args:
        model_file: a model file (default: the nominal ``models/verne.toml``).
        tool_mm: the tool length l_u (mm) whose cylinder the geometry models
            carry on link ``tool``; 0: no tool.

    Returns:
        A :class:`Robot`.
    """
    from verne_mb.kinematics import closure
    from verne_mb.model import params
    from verne_mb.verdict import collision

    machine = closure.build(params.load(model_file))
    visual, _ = collision.visual_model(machine, tool_mm)
    return Robot(
        model=machine.model,
        constraints=list(machine.constraints),
        collision_model=collision.build(machine, tool_mm).geom_model,
        visual_model=visual,
        q0=machine.home_q.copy(),
        machine=machine,
    )
