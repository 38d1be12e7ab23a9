"""What every symbol of the model file and of the report stands for.

One table, :data:`SYMBOLS`: symbol -> (meaning, unit). It covers every
top-level number of a model file (``models/verne.toml``) and the quantities
the report prints (tilt, joint angles, margins, comparison measures). The
report's model table takes its units and meanings from here, so a symbol is
explained in one place. Frame: the paper's fixed frame, origin O, z
pointing down; "platform frame": origin P, axes parallel to the fixed
frame when the platform is not tilted.
"""

from __future__ import annotations

from typing import NamedTuple


class Symbol(NamedTuple):
    """One entry of the table.

    Attributes:
        meaning: what the symbol is, in a sentence without its value.
        unit: ``mm``, ``deg``, ``m^3``, or ``-`` for a pure number.
    """

    meaning: str
    unit: str


SYMBOLS: dict[str, Symbol] = {
    # -- leg I: rods 11, 12 on slider 1 --------------------------------------------
    "d1": Symbol("x of the base joints A11 and A12 on slider 1", "mm"),
    "D1": Symbol("x of the platform joints B11 and B12, in the platform frame", "mm"),
    "r1": Symbol("half the y distance between the base joints A11 and A12", "mm"),
    "R1": Symbol(
        "half the y distance between the platform joints B11 and B12 (larger than r1: leg I is a trapezoid)", "mm"
    ),
    "L1": Symbol("length of rods 11 and 12, joint centre to joint centre", "mm"),
    # -- legs II and III: parallelograms ------------------------------------------
    "d2": Symbol("x of the base joints A21 (slider 2) and A31 (slider 3)", "mm"),
    "D2": Symbol("x of the platform joints B21 and B31, in the platform frame", "mm"),
    "r4": Symbol("distance in y of the base joints of legs II and III from the plane y = 0", "mm"),
    "R2": Symbol("distance in y of the platform joints of legs II and III from the platform's plane y = 0", "mm"),
    "L2": Symbol("length of rods 21 and 22 (leg II)", "mm"),
    "L3": Symbol("length of rods 31 and 32 (leg III)", "mm"),
    "e": Symbol(
        "offset along +x of rods 22 and 32 from rods 21 and 31, the same on the sliders and "
        "on the platform (the side of each parallelogram)",
        "mm",
    ),
    # -- actuators ----------------------------------------------------------------------
    "rho_min": Symbol("lowest value of every slider height rho_i (start of the stroke)", "mm"),
    "rho_max": Symbol("highest value of every slider height rho_i (end of the stroke)", "mm"),
    "rho_i": Symbol("height z of slider i (i = 1, 2, 3), that is of its base joint centres", "mm"),
    "slider_speed_max": Symbol("largest speed of every slider along its guideway (designed value)", "mm/s"),
    "rapid_feed": Symbol("speed of the tool tip in a rapid move (G0) of a part program (designed value)", "mm/min"),
    # -- interference --------------------------------------------------------------------
    "z_hood": Symbol("z of the hood's lower face; the platform's top must stay below it", "mm"),
    "l_p1": Symbol("length of the spindle nose below P, along the platform's z axis", "mm"),
    "l_p2": Symbol("height of the platform body above P, along the platform's z axis", "mm"),
    "z_table": Symbol("z of the tilting table's upper face; the tool tip must stay above it", "mm"),
    "tool_lengths": Symbol("the tool lengths l_u the report studies", "mm"),
    "l_u": Symbol("length of the tool beyond the spindle nose", "mm"),
    "d_pu": Symbol("distance from P to the tool tip U along the platform's z axis, l_p1 + l_u", "mm"),
    # -- poses ---------------------------------------------------------------------------
    "P": Symbol("centre of the platform, the point whose workspace is measured (x, y, z)", "mm"),
    "U": Symbol("tool tip, P moved by d_pu along the tilted platform z axis (Eq. 17)", "mm"),
    "alpha": Symbol("tilt of the platform about x, the one rotation the legs leave it", "deg"),
    "alpha1": Symbol("tilt at which leg I is singular, arccos(r1 / R1) (Eq. 16); |alpha| stays below it", "deg"),
    # -- passive joints ------------------------------------------------------------------
    "psi": Symbol(
        "first angle of a joint housing, about y (housing orientation Ry(psi) Rx(theta) Rz(phi), Eq. 12)", "deg"
    ),
    "theta": Symbol("second angle of a joint housing, about the new x", "deg"),
    "phi": Symbol("third angle of a joint housing, about the new z", "deg"),
    "delta": Symbol(
        "first angle of a rod in its joint housing: the rod direction is Ry(delta) Rx(beta) e_z in housing coordinates",
        "deg",
    ),
    "beta": Symbol("second angle of a rod in its joint housing, about the housing's turned x axis", "deg"),
    "beta_max": Symbol(
        "the ball joint's limit: |beta| may reach beta_max(delta), a tabulated curve (INA GLK 3)", "deg"
    ),
    # -- what the report measures ------------------------------------------------------
    "volume": Symbol("volume of a workspace (of P or of U)", "m^3"),
    "IoU": Symbol("intersection over union of the two workspaces on a common voxel grid: 1 when they coincide", "-"),
    "hausdorff": Symbol(
        "largest distance from a boundary voxel of one workspace to the other workspace's boundary", "mm"
    ),
    "serial_margin": Symbol("smallest angle between a rod and the horizontal plane; 0 at a serial singularity", "deg"),
    "sigma_min": Symbol(
        "smallest singular value of the passive closure Jacobian (closure residual in "
        "metres per radian of the passive joints); 0 at a parallel singularity",
        "m/rad",
    ),
}


def describe(symbol: str) -> Symbol:
    """The meaning and unit of ``symbol``.

    Raises:
        KeyError: naming the symbol when the table has no entry for it.
    """
    try:
        return SYMBOLS[symbol]
    except KeyError:
        raise KeyError(f"no entry for the symbol {symbol!r} in verne_mb.model.symbols") from None
