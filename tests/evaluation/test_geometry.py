"""Known-answer tests for the mesh metrics."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from multiply.evaluation.geometry import (
    align_centroid,
    chamfer_cm,
    normal_consistency,
    occupancy,
    p2s_cm,
    point_to_surface_distance,
    v_iou,
)

N = 20_000  # surface samples: enough for ~0.05 cm noise, fast on two cores


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=0.5)


@pytest.fixture(scope="module")
def big_sphere(sphere: trimesh.Trimesh) -> trimesh.Trimesh:
    out = sphere.copy()
    out.apply_scale(1.1)
    return out


@pytest.fixture(scope="module")
def box_pair() -> tuple[trimesh.Trimesh, trimesh.Trimesh]:
    gt = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    pred = gt.copy()
    pred.apply_translation((0.1, 0.0, 0.0))
    return pred, gt


def test_identical_meshes(sphere: trimesh.Trimesh) -> None:
    assert chamfer_cm(sphere, sphere, n=N) == 0.0
    assert p2s_cm(sphere, sphere, n=N) == pytest.approx(0.0, abs=1e-9)
    assert normal_consistency(sphere, sphere, n=N) == pytest.approx(1.0, abs=1e-12)
    assert v_iou(sphere, sphere, pitch=0.05) == 1.0


def test_scaled_sphere(sphere: trimesh.Trimesh, big_sphere: trimesh.Trimesh) -> None:
    # radii 0.50 m and 0.55 m: every surface point is 5 cm from the other surface
    assert p2s_cm(big_sphere, sphere, n=N) == pytest.approx(5.0, abs=0.05)
    assert p2s_cm(sphere, big_sphere, n=N) == pytest.approx(5.0, abs=0.05)
    assert chamfer_cm(big_sphere, sphere, n=N) == pytest.approx(5.0, abs=0.1)
    assert normal_consistency(big_sphere, sphere, n=N) > 0.999
    assert v_iou(big_sphere, sphere, pitch=0.02) == pytest.approx((1 / 1.1) ** 3, abs=0.01)


def test_translated_box(box_pair: tuple[trimesh.Trimesh, trimesh.Trimesh]) -> None:
    pred, gt = box_pair
    # unit cube shifted 10 cm along x; exact mean distance over the 6 faces (see docs):
    # (0.1 [+x face] + 0.08133 [-x face, edge-limited] + 4 * 0.005 [side strips]) / 6 m
    expected = (0.1 + (1 - 0.8**3) / 6 + 4 * 0.005) / 6 * 100
    assert p2s_cm(pred, gt, n=50_000) == pytest.approx(expected, abs=0.05)
    assert p2s_cm(gt, pred, n=50_000) == pytest.approx(expected, abs=0.05)
    # sample-to-sample Chamfer is biased up by the sample spacing on the coincident faces
    assert expected < chamfer_cm(pred, gt, n=50_000) < expected + 0.5
    assert v_iou(pred, gt, pitch=0.02) == pytest.approx(0.9 / 1.1, abs=1e-9)


def test_align_centroid(box_pair: tuple[trimesh.Trimesh, trimesh.Trimesh]) -> None:
    pred, gt = box_pair
    aligned = align_centroid(pred, gt)
    assert np.allclose(aligned.centroid, gt.centroid)
    assert np.allclose(pred.centroid, (0.1, 0, 0))  # input untouched
    assert chamfer_cm(aligned, gt, n=N) == pytest.approx(0.0, abs=1e-9)
    assert v_iou(aligned, gt, pitch=0.02) == pytest.approx(1.0)


def test_point_to_surface_distance_box() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    pts = np.array([[1.0, 0, 0], [0, 0, 0], [0.7, 0.7, 0], [0.6, 0.6, 0.6], [0.2, 0.5, -0.1]])
    expected = [0.5, 0.5, np.hypot(0.2, 0.2), np.sqrt(3) * 0.1, 0.0]
    assert np.allclose(point_to_surface_distance(pts, box), expected, atol=1e-12)


def test_point_to_surface_matches_trimesh(sphere: trimesh.Trimesh) -> None:
    pytest.importorskip("rtree")  # trimesh.proximity needs it; ours does not
    pts = np.random.default_rng(0).normal(scale=0.6, size=(2000, 3))
    _, ref, _ = trimesh.proximity.closest_point(sphere, pts)
    assert np.allclose(point_to_surface_distance(pts, sphere), ref, atol=1e-9)


def test_occupancy_open_mesh(sphere: trimesh.Trimesh) -> None:
    holed = sphere.copy()
    holed.update_faces(np.arange(len(holed.faces)) % 97 != 0)  # punch ~50 small holes
    assert not holed.is_watertight
    pts = np.random.default_rng(1).uniform(-0.6, 0.6, size=(20_000, 3))
    closed = occupancy(sphere, pts)
    assert (closed == (np.linalg.norm(pts, axis=1) < 0.5)).mean() > 0.99
    # one ray direction leaks through the holes; the 5-direction vote recovers the closed answer
    assert (occupancy(holed, pts, n_rays=5) != closed).mean() < 1e-3
    assert (occupancy(holed, pts, n_rays=1) != closed).sum() > (
        occupancy(holed, pts, n_rays=5) != closed
    ).sum()
    assert v_iou(holed, sphere, pitch=0.025) > 0.97


def test_occupancy_rejects_even_votes(sphere: trimesh.Trimesh) -> None:
    with pytest.raises(ValueError):
        occupancy(sphere, np.zeros((1, 3)), n_rays=4)


def test_intersection_volume_of_overlapping_boxes():
    from multiply.evaluation.geometry import intersection_volume_l

    a = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    b = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    b.apply_translation((0.1, 0.0, 0.0))  # overlap 0.1 x 0.2 x 0.2 m = 4 litres
    assert intersection_volume_l(a, b, pitch=0.01) == pytest.approx(4.0, rel=0.03)
    b.apply_translation((0.15, 0.0, 0.0))  # apart
    assert intersection_volume_l(a, b, pitch=0.01) == 0.0
