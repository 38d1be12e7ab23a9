"""The multibody machine assembled, and the closure solves under one name.

:func:`build` makes the :class:`verne_mb.model.machine.Machine` of a model
file and assembles it at its home pose. The solves on its closures live by
job, and their names stay importable from here:

* :mod:`verne_mb.kinematics.forward`: the constrained forward kinematics
  (sliders -> pose: :func:`solve`, :class:`FKResult`, its statuses);
* :mod:`verne_mb.kinematics.continuation`: following a branch along a path
  (:class:`Continuation`, :func:`newton_at`, :func:`continue_to`);
* :mod:`verne_mb.kinematics.seeds`: starting configurations;
* :mod:`verne_mb.kinematics.working_mode`: the working-mode rule;
* :mod:`verne_mb.kinematics.assembly_map`: the home branch on a coarse
  grid, for sampling (:class:`AssemblyMap`).

Units: mm and degrees in and out, Pinocchio's m and rad in ``q``.
"""

from __future__ import annotations

from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics.assembly_map import (  # noqa: F401 (re-exported)
    BRANCH_TOL_ABS,
    BRANCH_TOL_PER_M,
    MAP_STEP_MM,
    REACH_STEPS,
    AssemblyMap,
)
from verne_mb.kinematics.continuation import (  # noqa: F401 (re-exported)
    MAX_CONTINUATION_STEPS,
    NO_CLOSURE_RESIDUAL,
    STEP_HALVINGS,
    STEP_NEWTON_ITER,
    Continuation,
    Linearization,
    Reached,
    continue_to,
    linearize,
    newton_at,
    tangent_step,
)
from verne_mb.kinematics.forward import (  # noqa: F401 (re-exported)
    SIGMA_TOL,
    STROKE_MARGIN,
    TOL,
    TOL_STOP,
    WALK,
    FKResult,
    Pose,
    passive_sigma_min,
    platform_tangent,
    pose_of,
    solve,
)
from verne_mb.kinematics.seeds import analytic_seed, closed_form_seed, home_seed  # noqa: F401 (re-exported)
from verne_mb.kinematics.status import STATUSES, UNASSEMBLABLE_REASONS, Reason, Status  # noqa: F401 (re-exported)
from verne_mb.kinematics.working_mode import (  # noqa: F401 (re-exported)
    MAX_PLATFORM_ROTATION_DEG,
    mode_reason,
    platform_rotation_deg,
    working_mode,
)
from verne_mb.model.machine import Machine
from verne_mb.model.params import Params
from verne_mb.rotations import matrices_from_rpy_deg  # noqa: F401 (re-exported)

#: The model-file keys that place the joints and size the rods.
_GEOMETRY_KEYS = ("d1", "D1", "r1", "R1", "L1", "d2", "D2", "r4", "R2", "L2", "L3", "e")


def build(params: Params) -> Machine:
    """The machine of a model file, assembled at its home pose.

    Raises:
        ModelFileError: key ``home.rho`` when the home pose does not assemble
            in the working mode.
    """
    machine = Machine.from_params(params)
    res = solve(machine, params.home_rho, home_seed(machine), max_iter=100, sigma=True, retry_home=False)
    if not res.ok:
        raise ModelFileError(
            "home.rho",
            f"the model does not assemble at the home pose "
            f"{list(params.home_rho)} mm: {res.status} ({res.message}); "
            f"move the home pose or check the geometry keys "
            f"{', '.join(_GEOMETRY_KEYS)}",
            params.source,
        )
    machine.home_q = res.q
    return machine
