"""Surface and volume metrics between a reconstructed mesh and a ground-truth mesh.

Meshes are :class:`trimesh.Trimesh` in metres, in the same frame (camera space for the primary
figures; see :func:`align_centroid` for the per-person centroid-aligned variants). Functions whose
name ends in ``_cm`` return centimetres; every function returns a python ``float``.

Definitions (see also ``docs/evaluation.md``):

* **V-IoU** -- occupancy of both meshes at the centres of one shared voxel grid, IoU of the two
  occupied sets. Inside/outside is a majority vote of ray parity over several fixed directions.
* **Chamfer** -- ``0.5 * (mean_p min_q |p - q| + mean_q min_p |q - p|)`` over surface samples,
  i.e. the mean of the two directional mean Euclidean (not squared) distances.
* **P2S** -- mean exact point-to-triangle distance from pred surface samples to the gt surface.
* **Normal consistency** -- mean ``|cos|`` between the face normals of nearest-neighbour sample
  pairs, averaged over both directions.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

__all__ = [
    "align_centroid",
    "align_depth",
    "depth_scale",
    "chamfer_cm",
    "normal_consistency",
    "occupancy",
    "p2s_cm",
    "point_to_surface_distance",
    "sample_surface",
    "v_iou",
]

# Ray directions for the parity vote: generic (not axis- or diagonal-aligned) so that rays from
# voxel centres seldom graze the edges of axis-aligned geometry.
_RAY_DIRS = np.array(
    [
        [0.8324, 0.4433, 0.3327],
        [-0.3712, 0.8541, 0.3643],
        [-0.2913, -0.4175, 0.8609],
        [0.5062, -0.7791, -0.3698],
        [-0.7219, 0.1566, -0.6739],
        [0.1203, 0.9012, -0.4164],
        [-0.6651, -0.6247, 0.4090],
    ]
)
_RAY_DIRS = _RAY_DIRS / np.linalg.norm(_RAY_DIRS, axis=1, keepdims=True)
_RAY_CHUNK = 500_000


def align_centroid(pred: trimesh.Trimesh, gt: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy of ``pred`` translated so its area-weighted surface centroid equals ``gt``'s.

    The surface centroid (``Trimesh.centroid``: face centroids weighted by face area) is used
    rather than the volume centroid because it is defined for non-watertight meshes too.
    """
    out = pred.copy()
    out.apply_translation(np.asarray(gt.centroid) - np.asarray(pred.centroid))
    return out


def align_depth(pred: trimesh.Trimesh, gt: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy of ``pred`` (camera frame) scaled about the camera centre so its surface centroid is
    as far from the camera as ``gt``'s.

    Scaling about the camera centre leaves every projection unchanged: it is the one degree of
    freedom a single view cannot observe (a taller person farther away looks the same), so this
    removes only what monocular scale leaves undetermined, not an image-plane error.
    """
    out = pred.copy()
    out.apply_scale(depth_scale(pred.centroid, gt.centroid))
    return out


def depth_scale(pred_point: np.ndarray, gt_point: np.ndarray) -> float:
    """The factor about the camera centre (the origin) that puts ``pred_point`` as far from the
    camera as ``gt_point``: ``|gt| / |pred|``, and 1 when ``pred_point`` is the centre itself.
    Shared by :func:`align_depth` (mesh centroids) and the protocol's depth-aligned joints."""
    d_pred = float(np.linalg.norm(pred_point))
    return float(np.linalg.norm(gt_point)) / d_pred if d_pred > 0 else 1.0


def sample_surface(mesh: trimesh.Trimesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-uniform surface samples ``[n, 3]`` and the unit normals of their faces."""
    points, face_idx = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[face_idx])


def _closest_on_triangles(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Closest point to each ``p[i]`` on triangle ``tri[i]`` (Voronoi-region test), ``[M, 3]``."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap, bp, cp = b - a, c - a, p - a, p - b, p - c

    def dot(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return np.einsum("ij,ij->i", u, v)[:, None]

    d1, d2 = dot(ab, ap), dot(ac, ap)
    d3, d4 = dot(ab, bp), dot(ac, bp)
    d5, d6 = dot(ab, cp), dot(ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        on_ab = a + ab * (d1 / (d1 - d3))
        on_ac = a + ac * (d2 / (d2 - d6))
        on_bc = b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)))
        denom = va + vb + vc
        inner = a + ab * (vb / denom) + ac * (vc / denom)
    conds = [
        (d1 <= 0) & (d2 <= 0),
        (d3 >= 0) & (d4 <= d3),
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),
        (d6 >= 0) & (d5 <= d6),
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),
        (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0),
    ]
    out = np.select(conds, [a, b, on_ab, c, on_ac, on_bc], default=inner)
    bad = ~np.isfinite(out).all(axis=1)  # degenerate (zero-area) triangles: nearest vertex
    if bad.any():
        corners = tri[bad]
        k = np.linalg.norm(corners - p[bad, None], axis=2).argmin(axis=1)
        out[bad] = corners[np.arange(len(k)), k]
    return out


def point_to_surface_distance(points: np.ndarray, mesh: trimesh.Trimesh) -> np.ndarray:
    """Exact Euclidean distance ``[N]`` from each point to the triangles of ``mesh``.

    Candidates are the faces with the ``k`` nearest centroids (KD-tree). The answer is certified
    exact when the best distance found is at most ``r_k - R``, where ``r_k`` is the k-th centroid
    distance and ``R`` the largest face circumradius about its centroid (every other face is then
    at least that far); uncertified points are retried with ``4k`` candidates, up to all faces.
    """
    points = np.asarray(points, dtype=np.float64)
    tris = np.asarray(mesh.triangles, dtype=np.float64)
    cent = tris.mean(axis=1)
    r_max = float(np.linalg.norm(tris - cent[:, None], axis=2).max())
    tree, n_faces = cKDTree(cent), len(tris)
    result = np.full(len(points), np.inf)
    todo, k = np.arange(len(points)), min(16, n_faces)
    while todo.size:
        step = max(1, 2_000_000 // k)
        for s in range(0, todo.size, step):
            idx = todo[s : s + step]
            cd, ci = tree.query(points[idx], k=k)
            cd, ci = cd.reshape(len(idx), k), ci.reshape(len(idx), k)
            q = np.repeat(points[idx], k, axis=0)
            near = _closest_on_triangles(q, tris[ci.ravel()])
            d = np.linalg.norm(near - q, axis=1).reshape(len(idx), k).min(axis=1)
            ok = (d <= cd[:, -1] - r_max) | (k == n_faces)
            result[idx[ok]] = d[ok]
        todo = np.flatnonzero(~np.isfinite(result))
        k = min(4 * k, n_faces)
    return result


def p2s_cm(pred: trimesh.Trimesh, gt: trimesh.Trimesh, n: int = 100_000, seed: int = 0) -> float:
    """Point-to-surface distance (cm): mean exact distance of ``n`` pred samples to gt's faces."""
    points, _ = sample_surface(pred, n, seed)
    return float(point_to_surface_distance(points, gt).mean() * 100.0)


def chamfer_cm(
    pred: trimesh.Trimesh, gt: trimesh.Trimesh, n: int = 100_000, seed: int = 0
) -> float:
    """Symmetric Chamfer distance (cm) between ``n`` surface samples of each mesh.

    ``0.5 * (mean_{p in P} min_{q in G} |p - q| + mean_{q in G} min_{p in P} |q - p|)`` with
    Euclidean (unsquared) distances; both meshes are sampled with the same ``seed``, so identical
    meshes give exactly 0.
    """
    p, _ = sample_surface(pred, n, seed)
    g, _ = sample_surface(gt, n, seed)
    d_pg, _ = cKDTree(g).query(p)
    d_gp, _ = cKDTree(p).query(g)
    return float(0.5 * (d_pg.mean() + d_gp.mean()) * 100.0)


def normal_consistency(
    pred: trimesh.Trimesh, gt: trimesh.Trimesh, n: int = 100_000, seed: int = 0
) -> float:
    """Mean ``|cos|`` of face normals at nearest-neighbour sample pairs, both directions, in [0, 1].

    The absolute value makes the score independent of face orientation (winding).
    """
    p, pn = sample_surface(pred, n, seed)
    g, gn = sample_surface(gt, n, seed)
    _, i_pg = cKDTree(g).query(p)
    _, i_gp = cKDTree(p).query(g)
    nc_pg = np.abs(np.einsum("ij,ij->i", pn, gn[i_pg])).mean()
    nc_gp = np.abs(np.einsum("ij,ij->i", gn, pn[i_gp])).mean()
    return float(0.5 * (nc_pg + nc_gp))


def occupancy(mesh: trimesh.Trimesh, points: np.ndarray, n_rays: int = 5) -> np.ndarray:
    """Boolean inside-mask ``[N]`` by majority vote of ray parity over ``n_rays`` directions.

    A ray from an inside point crosses a closed surface an odd number of times. For a mesh with
    holes, or a ray that grazes an edge (counted twice), one direction can be wrong; a point is
    inside when more than half of the directions say so. Points outside the mesh's bounding box
    are outside without casting rays. ``n_rays`` must be odd and at most 7.
    """
    if n_rays % 2 == 0 or not 1 <= n_rays <= len(_RAY_DIRS):
        raise ValueError(f"n_rays must be odd and in [1, {len(_RAY_DIRS)}], got {n_rays}")
    points = np.asarray(points, dtype=np.float64)
    lo, hi = mesh.bounds
    cand = np.flatnonzero(((points >= lo) & (points <= hi)).all(axis=1))
    votes = np.zeros(len(cand), dtype=np.int64)
    for direction in _RAY_DIRS[:n_rays]:
        for s in range(0, len(cand), _RAY_CHUNK):
            origins = points[cand[s : s + _RAY_CHUNK]]
            dirs = np.broadcast_to(direction, origins.shape).copy()
            _, ray_idx = mesh.ray.intersects_id(origins, dirs, multiple_hits=True)
            hits = np.bincount(np.asarray(ray_idx, dtype=np.int64), minlength=len(origins))
            votes[s : s + _RAY_CHUNK] += hits % 2
    inside = np.zeros(len(points), dtype=bool)
    inside[cand] = 2 * votes > n_rays
    return inside


def voxel_centres(a: trimesh.Trimesh, b: trimesh.Trimesh, pitch: float = 0.01) -> np.ndarray:
    """``[N, 3]`` centres of the voxel grid of edge ``pitch`` spanning both meshes' bounding boxes."""
    lo = np.minimum(a.bounds[0], b.bounds[0])
    hi = np.maximum(a.bounds[1], b.bounds[1])
    shape = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
    axes = [lo[i] + (np.arange(shape[i]) + 0.5) * pitch for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def v_iou(
    pred: trimesh.Trimesh, gt: trimesh.Trimesh, *, pitch: float = 0.01, n_rays: int = 5
) -> float:
    """Volumetric IoU of the two meshes on one voxel grid of edge ``pitch`` metres.

    The grid spans the union of both bounding boxes (:func:`voxel_centres`); a voxel counts as
    occupied when its centre is inside (:func:`occupancy`). Two empty occupancies give 1.0.
    """
    centres = voxel_centres(pred, gt, pitch)
    a = occupancy(pred, centres, n_rays)
    b = occupancy(gt, centres, n_rays)
    union = np.count_nonzero(a | b)
    return 1.0 if union == 0 else float(np.count_nonzero(a & b) / union)


def intersection_volume_l(a: trimesh.Trimesh, b: trimesh.Trimesh, *, pitch: float = 0.01, n_rays: int = 5) -> float:
    """Volume (litres) inside both meshes, on a voxel grid of edge ``pitch`` over their box overlap.

    Interpenetration between two people: 0 when the bodies only touch.
    """
    lo = np.maximum(a.bounds[0], b.bounds[0])
    hi = np.minimum(a.bounds[1], b.bounds[1])
    if np.any(hi <= lo):
        return 0.0
    shape = np.maximum(np.ceil((hi - lo) / pitch).astype(int), 1)
    axes = [lo[i] + (np.arange(shape[i]) + 0.5) * pitch for i in range(3)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    both = occupancy(a, centres, n_rays) & occupancy(b, centres, n_rays)
    return float(np.count_nonzero(both) * pitch**3 * 1000.0)
