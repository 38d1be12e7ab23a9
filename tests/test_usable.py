"""The usable machining volume: the box and cube searches against brute force,
and their verification by the multibody verdict (verne_mb.workspace.usable)."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from verne_mb.kinematics import analytic
from verne_mb.verdict.checker import Checker
from verne_mb.verdict.constraints import constraint_names
from verne_mb.workspace import sampling, usable, volumes

DOC = Path(__file__).resolve().parent.parent / "docs" / "usable.md"
shapes = st.tuples(st.integers(1, 6), st.integers(1, 6), st.integers(1, 6))
#: small boolean grids: any (Hypothesis shrinks them) or dense random ones (large boxes)
grids = st.one_of(
    shapes.flatmap(lambda shape: arrays(bool, shape, elements=st.booleans())),
    st.tuples(shapes, st.floats(0.6, 1.0), st.integers(0, 2**32 - 1)).map(
        lambda t: np.random.default_rng(t[2]).random(t[0]) < t[1]
    ),
)


def brute_box(G: np.ndarray, offset: int) -> int:
    """The largest measure prod(n_i - offset) over every all-True box, by enumeration."""
    nx, ny, nz = G.shape
    S = np.zeros((nx + 1, ny + 1, nz + 1), dtype=int)
    S[1:, 1:, 1:] = G.cumsum(0).cumsum(1).cumsum(2)
    best = 0
    for a0 in range(nx):
        for a1 in range(a0 + 1, nx + 1):
            for b0 in range(ny):
                for b1 in range(b0 + 1, ny + 1):
                    for c0 in range(nz):
                        for c1 in range(c0 + 1, nz + 1):
                            inside = (
                                S[a1, b1, c1]
                                - S[a0, b1, c1]
                                - S[a1, b0, c1]
                                - S[a1, b1, c0]
                                + S[a0, b0, c1]
                                + S[a0, b1, c0]
                                + S[a1, b0, c0]
                                - S[a0, b0, c0]
                            )
                            n = (a1 - a0) * (b1 - b0) * (c1 - c0)
                            if inside == n:
                                m = max(a1 - a0 - offset, 0) * max(b1 - b0 - offset, 0) * max(c1 - c0 - offset, 0)
                                best = max(best, m)
    return best


@settings(max_examples=150, deadline=None)
@given(G=grids, offset=st.sampled_from([0, 1]), coarse=st.booleans())
def test_the_box_search_finds_the_largest_all_feasible_box_that_enumeration_finds(G, offset, coarse):
    """Histogram search over layer pairs (with or without the coarse start) against enumerating every box."""
    found = usable.largest_true_box(G, offset, coarse_above=0 if coarse else 10**9)
    best = brute_box(G, offset)
    if best == 0:
        assert found is None
        return
    lo, hi = found
    assert G[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, lo[2] : hi[2] + 1].all()
    assert np.prod([h - l_ + 1 - offset for l_, h in zip(lo, hi)]) == best


def test_the_box_search_on_a_grid_too_large_to_enumerate_finds_a_planted_box():
    """A box planted in a sparse random grid, larger than any a 10 % density can
    hold elsewhere: the coarse-started search returns exactly it."""
    rng = np.random.default_rng(3)
    G = rng.random((60, 50, 40)) < 0.1
    G[7:40, 11:30, 5:33] = True
    assert usable.largest_true_box(G) == ((7, 11, 5), (39, 29, 32))


@settings(max_examples=150, deadline=None)
@given(G=grids)
def test_the_cube_search_finds_the_largest_all_feasible_cube_that_enumeration_finds(G):
    """Bisection with window sums against trying every corner and every edge."""
    best = 0
    for n in range(1, min(G.shape) + 1):
        for i, j, k in np.ndindex(*(s - n + 1 for s in G.shape)):
            if G[i : i + n, j : j + n, k : k + n].all():
                best = n
                break
    found = usable.largest_true_cube(G)
    if best == 0:
        assert found is None
        return
    (i, j, k), n = found
    assert n == best and G[i : i + n, j : j + n, k : k + n].all()


def test_a_box_spans_voxel_centres_in_the_machine_frame():
    """Voxels i..j along an axis give a box from centre i to centre j: (j - i) voxels long."""
    G = np.zeros((6, 5, 4), dtype=bool)
    G[1:5, 1:4, 0:3] = True
    occ = volumes.Occupancy(np.array([-10.0, 20.0, 1000.0]), 5.0, G)
    box = usable.largest_box(occ)
    assert box.min_mm == (-5.0, 25.0, 1000.0) and box.max_mm == (10.0, 35.0, 1010.0)
    assert box.size_mm == (15.0, 10.0, 10.0) and box.volume_m3 == pytest.approx(1.5e-6)
    cube = usable.largest_cube(occ)
    assert min(cube.size_mm) == max(cube.size_mm) == 10.0


@pytest.fixture(scope="module")
def checker(machine):
    return Checker(machine)


def _feasible_tip(p, tool_mm: float) -> np.ndarray:
    """The tool tip of the pose at strokes (400, 420, 420) (feasible, docs' example), mm, by the closed form."""
    X, ok = analytic.fk([400.0, 420.0, 420.0], p)
    assert ok
    P = np.array(X[:3])
    a = np.radians(X[3])
    return P + (p.l_p1 + tool_mm) * np.array([0.0, -np.sin(a), np.cos(a)])


def test_a_small_box_around_a_feasible_pose_passes_and_the_same_box_stretched_below_the_table_fails(checker, nominal):
    """The verification can fail: stretched 400 mm down (z grows downward) the
    box reaches below the table, where the tool tip cannot go; the failing
    points are on its faces, at the far end, and the verdict names why."""
    tool = 100.0
    U = _feasible_tip(nominal, tool)
    small = usable.Box(tuple(U - 20.0), tuple(U + 20.0))
    ok = usable.verify(usable.TipVerdict(checker, tool), small, face_step_mm=10.0, interior_step_mm=20.0)
    assert ok.ok and ok.face_points == 98 and ok.interior_points == 1
    stretched = usable.Box(small.min_mm, (small.max_mm[0], small.max_mm[1], small.max_mm[2] + 400.0))
    bad = usable.verify(usable.TipVerdict(checker, tool), stretched, face_step_mm=10.0, interior_step_mm=20.0)
    assert not bad.ok and bad.failed_face > 0 and bad.causes
    assert bad.failed_mm[:, 2].min() > small.max_mm[2]  # only beyond the box that passed
    # the JSON carries the same verdict, under the keys docs/usable.md lists, and a copy of the causes
    row = next(line for line in DOC.read_text().splitlines() if line.startswith("| `verification` |"))
    data = bad.as_dict()
    assert list(data) == re.findall(r"`(\w+)`", row.split("|")[2])
    assert data["ok"] is False and data["failed_face"] == bad.failed_face and data["causes"] == bad.causes
    assert data["causes"] is not bad.causes and json.loads(json.dumps(data)) == data


def test_the_verdict_at_tool_tips_agrees_with_the_one_pose_check_of_the_closed_form_strokes(checker, nominal):
    """Batch verdict (the machine's inverse kinematics, batch solve) against the
    one-pose check (full cold solve) at the paper's closed-form strokes."""
    tool = 50.0
    rng = np.random.default_rng(5)
    tips = _feasible_tip(nominal, tool) + rng.uniform(-300.0, 300.0, (24, 3))
    feasible, _ = usable.verdict_at_tool_tips(checker, tips, tool)
    P, _, valid = analytic.platform_of_tool_tip(tips, nominal.l_p1 + tool, nominal)
    rho, _, ok = analytic.ik(P[:, 0], P[:, 1], P[:, 2], nominal)
    one = [bool(v and o) and checker.check(r, tool, "coal", margins=False).feasible for r, v, o in zip(rho, valid, ok)]
    assert np.array_equal(feasible, one)
    assert 3 <= feasible.sum() <= 21  # both verdicts occur among the points


def test_the_search_drops_what_the_multibody_verdict_rejects_and_ends_on_a_box_that_passes(checker, nominal):
    """An occupancy that wrongly claims a column 440 mm deep below a feasible
    tool tip (through the table): its box fails, the failing voxels are
    dropped, and the search ends on a smaller box whose every lattice point
    the multibody verdict accepts, checked again on a finer lattice."""
    tool = 100.0
    U = _feasible_tip(nominal, tool)
    G = np.ones((5, 5, 45), dtype=bool)
    occ = volumes.Occupancy(U - 20.0, 10.0, G)  # voxel centres from U - 20 mm, z to U + 420 mm
    res = usable.usable_volume(checker, occ, tool, face_step_mm=10.0, interior_step_mm=20.0)
    box, cube = res["largest_box"], res["largest_cube"]
    assert box.first.max_mm[2] == pytest.approx(U[2] + 420.0)
    assert box.rejected_points > 0 and box.verified and box.verification.ok
    assert box.box.volume_m3 < box.first.volume_m3 and box.box.max_mm[2] < nominal.z_table
    assert usable.verify(usable.TipVerdict(checker, tool), box.box, face_step_mm=5.0, interior_step_mm=10.0).ok
    # the cube search starts from the grid the box's verification corrected: nothing left to reject
    assert cube.verified and cube.edge_mm == 40.0 and cube.rejected_points == 0


def test_a_pessimistic_occupancy_is_grown_by_layers_the_multibody_verdict_accepts(checker, nominal):
    """An occupancy that claims only a 20 mm block around a feasible tool tip
    deep inside the workspace: the box grows layer by layer to the edge of the
    grid (every layer judged whole), and the grown box passes a finer lattice."""
    tool = 100.0
    U = _feasible_tip(nominal, tool)
    G = np.zeros((7, 7, 7), dtype=bool)
    G[2:5, 2:5, 2:5] = True
    occ = volumes.Occupancy(U - 30.0, 10.0, G)  # voxel centres U - 30 ... U + 30 mm
    res = usable.usable_volume(checker, occ, tool, face_step_mm=10.0, interior_step_mm=20.0)
    box, cube = res["largest_box"], res["largest_cube"]
    assert box.first.size_mm == (20.0, 20.0, 20.0) and box.grown_layers == 12 and box.verified  # two per face
    assert box.box.size_mm == (60.0, 60.0, 60.0) and cube.box.size_mm == (60.0, 60.0, 60.0)
    assert usable.verify(usable.TipVerdict(checker, tool), box.box, face_step_mm=3.0, interior_step_mm=10.0).ok


@pytest.fixture(scope="module")
def coal_run(nominal, tmp_path_factory):
    out = tmp_path_factory.mktemp("usable")
    plan = sampling.Plan.make(nominal, step_mm=55.0)
    sampling.run(nominal, plan, [100.0], "coal", out, workers=1, meshes=False)
    return plan, out


@pytest.mark.slow
def test_the_largest_box_of_a_sampled_workspace_passes_and_a_false_slab_is_verified_away(checker, nominal, coal_run):
    """The box found in the occupancy of a coarse coal run passes its own
    verification; with a slab of false feasible voxels glued to it (outside
    the reachable set) the occupancy alone gives a larger box, which the
    multibody verdict rejects, and the search ends on a verified box no
    larger than that one."""
    plan, out = coal_run
    data = sampling.load(out)
    feasible = volumes.feasible_mask(data, 0, constraint_names("coal"), ())
    occ = volumes.occupancy(nominal, plan, data, feasible, "U", nominal.l_p1 + 100.0, 20.0)
    res = usable.usable_volume(checker, occ, 100.0, face_step_mm=20.0, interior_step_mm=100.0)
    box = res["largest_box"]
    assert box.verified and box.verification.ok and res["largest_cube"].verified
    assert usable.verify(usable.TipVerdict(checker, 100.0), box.box, face_step_mm=20.0, interior_step_mm=100.0).ok
    # a slab 200 mm deep under the box (larger z, towards the table), marked feasible
    G = occ.grid.copy()
    lo = np.rint((np.array(box.box.min_mm) - occ.origin_mm) / occ.voxel_mm).astype(int)
    hi = np.rint((np.array(box.box.max_mm) - occ.origin_mm) / occ.voxel_mm).astype(int)
    G = np.pad(G, ((0, 0), (0, 0), (0, 12)))
    G[lo[0] : hi[0] + 1, lo[1] : hi[1] + 1, hi[2] : hi[2] + 11] = True
    doctored = volumes.Occupancy(occ.origin_mm, occ.voxel_mm, G)
    again = usable.usable_volume(checker, doctored, 100.0, face_step_mm=20.0, interior_step_mm=100.0)["largest_box"]
    assert again.first.volume_m3 > box.box.volume_m3 and again.rejected_points > 0
    assert again.verified and again.box.volume_m3 <= again.first.volume_m3
    assert usable.verify(usable.TipVerdict(checker, 100.0), again.box, face_step_mm=20.0, interior_step_mm=100.0).ok


def test_what_binds_a_box_is_read_one_voxel_beyond_each_face_and_names_the_table_below_it(checker, nominal):
    """A box whose lower face (z+, z down) lies 2 mm above the table: one voxel (5 mm) beyond it the tool tip is
    inside the table, and every point judged there fails; on the five other faces, a voxel beyond a small box
    around a feasible pose, every point passes (the one-pose check, a separate path, agrees at each face's centre)."""
    tool = 100.0
    U = _feasible_tip(nominal, tool)
    small = usable.Box(tuple(U - 20.0), tuple(U + 20.0))
    faces = usable.beyond_faces(usable.TipVerdict(checker, tool, "coal"), small, 5.0)
    assert list(faces) == list(usable.FACES)
    assert all(f["infeasible"] == 0 and f["points"] >= 4 for f in faces.values()), faces
    to_table = usable.Box(small.min_mm, (small.max_mm[0], small.max_mm[1], nominal.z_table - 2.0))
    z_plus = usable.beyond_faces(usable.TipVerdict(checker, tool, "coal"), to_table, 5.0)["z+"]
    assert z_plus["infeasible"] == z_plus["points"] and z_plus["causes"], z_plus
    centre = np.array([U[0], U[1], nominal.z_table + 3.0])
    rho, ok = inverse_strokes(nominal, centre, tool)
    if ok:  # the tool tip can be placed there: the one-pose check names a failing constraint too
        v = checker.check(tuple(rho), tool, "coal")
        assert not v.feasible and set(v.violations) <= set(z_plus["causes"])


def inverse_strokes(p, tip, tool):
    from verne_mb.kinematics import inverse

    rho, ok = inverse.strokes_of_many_points(p, np.atleast_2d(tip), p.l_p1 + tool)
    return rho[0], bool(ok[0])
