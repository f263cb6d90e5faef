import numpy as np
import pytest

from mavguide.guidance.polytope import Polytope, PolytopeError


def test_box_contains_and_vertices():
    box = Polytope.box([0, 0, -3], [1, 2, 0])
    assert box.vertices.shape == (8, 3)
    assert box.contains([0.5, 1.0, -1.0])
    assert not box.contains([1.5, 1.0, -1.0])
    assert not box.contains([1.0, 1.0, -1.0])  # on a face: not strictly inside
    assert box.penetration([0.5, 1.0, -1.0]) == pytest.approx(0.5)


def test_rows_are_unit_normals_and_margin_moves_faces():
    p = Polytope([[2, 0, 0], [-3, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], [2, 0, 1, 0, 1, 0])
    np.testing.assert_allclose(np.linalg.norm(p.A, axis=1), 1.0)
    assert p.contains([0.99, 0.5, 0.5]) and not p.contains([1.01, 0.5, 0.5])
    grown = p.expanded(0.5)
    assert grown.contains([1.4, 0.5, 0.5]) and not grown.contains([1.6, 0.5, 0.5])


@pytest.mark.parametrize("winding", [1, -1])
def test_prism_either_winding(winding):
    square = [[0, 0], [0, 2], [2, 2], [2, 0]][::winding]
    p = Polytope.prism(square, -3.0, 0.0)
    assert p.contains([1, 1, -1])
    assert not p.contains([1, 1, -3.5])
    assert not p.contains([3, 1, -1])


@pytest.mark.parametrize(
    "poly",
    [
        [[0, 0], [2, 2], [0, 2], [2, 0]],          # bow tie: self-intersecting
        [[0, 0], [4, 0], [1, 1], [0, 4]],          # concave
        [[0, 0], [1, 1], [2, 2]],                  # collinear
    ],
)
def test_prism_refuses_bad_polygons(poly):
    with pytest.raises(PolytopeError):
        Polytope.prism(poly, -3, 0)


def test_refuses_unbounded_empty_and_nonfinite():
    with pytest.raises(PolytopeError, match="unbounded"):
        Polytope([[1, 0, 0], [0, 1, 0], [0, 0, 1]], [1, 1, 1])
    box = Polytope.box([0, 0, 0], [1, 1, 1])
    with pytest.raises(PolytopeError, match="empty"):
        Polytope(box.A, [-1, 1, 1, 1, 1, 1])  # x <= -1 and x >= 0
    with pytest.raises(PolytopeError, match="finite"):
        Polytope(box.A, [np.nan, 1, 1, 1, 1, 1])
    with pytest.raises(PolytopeError):
        Polytope.box([0, 0, 0], [1, 0, 1])


def test_edges_and_box_bounds_of_a_box():
    box = Polytope.box([0, 0, -3], [1, 2, 0])
    np.testing.assert_array_equal(box.box_lo, [0, 0, -3])
    np.testing.assert_array_equal(box.box_hi, [1, 2, 0])
    assert box.edges.shape == (12, 2, 3)
    lengths = sorted(np.linalg.norm(box.edges[:, 1] - box.edges[:, 0], axis=1).round(12))
    assert lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4      # 4 edges along each axis
    # an edge's two ends differ in exactly one coordinate
    assert np.all(np.sum(np.abs(box.edges[:, 1] - box.edges[:, 0]) > 1e-12, axis=1) == 1)


def test_edges_of_a_pyramid_and_of_redundant_rows():
    # square pyramid: apex where four faces meet; 8 edges (4 base, 4 lateral)
    s = 1 / np.sqrt(2)
    A = [[0, 0, 1], [s, 0, -s], [-s, 0, -s], [0, s, -s], [0, -s, -s]]
    pyr = Polytope(A, [0, s, s, s, s])
    assert pyr.vertices.shape == (5, 3)
    assert pyr.edges.shape == (8, 2, 3)
    assert pyr.box_lo is None
    # a repeated row and a redundant far face add no edge
    box = Polytope.box([0, 0, 0], [1, 1, 1])
    dup = Polytope(np.vstack([box.A, box.A[:1], [[1, 1, 1]]]), np.concatenate([box.b, box.b[:1], [10.0]]))
    assert dup.edges.shape == (12, 2, 3)
    assert dup.box_lo is None


def test_box_bounds_with_redundant_axis_rows_take_the_tightest():
    eye = np.eye(3)
    p = Polytope(np.vstack([eye, -eye, eye[:1]]), [2, 1, 1, 0, 0, 0, 1.5])
    np.testing.assert_array_equal(p.box_hi, [1.5, 1, 1])
    np.testing.assert_array_equal(p.box_lo, [0, 0, 0])


def test_pickles_with_its_precomputed_data():
    # the Monte Carlo ships obstacles to worker processes
    import pickle

    tri = Polytope.prism([[0, 0], [4, 0], [1, 3]], -5.0, 0.0, name="tri")
    back = pickle.loads(pickle.dumps(tri))
    assert back.name == "tri"
    for attr in ("A", "b", "vertices", "edges"):
        np.testing.assert_array_equal(getattr(back, attr), getattr(tri, attr))
    for a, b in zip(back.distance_data, tri.distance_data, strict=True):
        np.testing.assert_array_equal(a, b)
    assert back.box_lo is None
