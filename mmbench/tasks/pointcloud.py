"""Point clouds back-projected from a rendered depth image, with the camera that rendered it.

A cloud is a fixed-size float32 array ``(N, 6)``: world-frame xyz (metres) and the RGB of
the same pixel in [0, 1]. Pixels are kept when they see something (not the sky: depth
below ``far``) inside the crop box; N of them are drawn without replacement by the given
generator (in the drawn order), and when fewer are valid the remaining rows are padding:
**all six values exactly 0**. The origin lies outside every crop box (checked), and its
colour would be black, so an all-zero row can never be a real point; encoders
(``SetTransformer``) and the point corruptions treat all-zero rows as the mask.
"""

from __future__ import annotations

import numpy as np

#: separates the point-sampling stream from the other seeded streams
POINTS_TAG = 0x9C1D


def valid_box(box: np.ndarray | list) -> np.ndarray:
    """``box`` as a (2, 3) float array [[xmin, ymin, zmin], [xmax, ymax, zmax]], checked."""
    b = np.asarray(box, np.float64)
    if b.shape != (2, 3) or not np.all(b[0] < b[1]):
        raise ValueError(f"crop box must be [[xmin, ymin, zmin], [xmax, ymax, zmax]] with "
                         f"min < max, got {np.asarray(box).tolist()}")
    if np.all((b[0] <= 0) & (b[1] >= 0)):
        raise ValueError(f"crop box {b.tolist()} contains the origin, which marks padding")
    return b


def back_project(depth: np.ndarray, origin: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """World points (H, W, 3) of a metric depth image (distance along the optical axis)."""
    return origin[None, None, :] + depth[..., None].astype(np.float64) * rays


def valid_pixels(xyz: np.ndarray, depth: np.ndarray, box: np.ndarray, far: float) -> np.ndarray:
    """Flat indices of the pixels that see a surface (depth < far) inside the box."""
    inside = np.all((xyz >= box[0]) & (xyz <= box[1]), axis=-1) & (depth < far)
    return np.flatnonzero(inside)


def sample_cloud(depth: np.ndarray, rgb: np.ndarray, origin: np.ndarray, rays: np.ndarray,
                 box: np.ndarray, n: int, rng: np.random.Generator, far: float,
                 allowed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(cloud (n, 6) float32, pixel index (n,) int64, -1 on padding rows)``.

    ``depth`` (H, W) metres, ``rgb`` (H, W, 3) uint8 of the same render; ``origin`` and
    ``rays`` from ``RGBDRenderer.camera_rays``; ``allowed`` (H * W bool, optional) the
    pixels a selection may keep (e.g. by segmentation class). Same points as
    ``back_project`` + ``valid_pixels``, computed only for the pixels whose depth the box
    allows."""
    flat = depth.reshape(-1)
    # only pixels whose depth can put them in the box: its corners' depths bound them
    corners = np.array(np.meshgrid(*box.T, indexing="ij")).reshape(3, -1).T
    cd = (corners - origin[None]) @ optical_axis(rays)
    lo, hi = max(float(cd.min()), 0.0), min(float(cd.max()), far)
    near = (flat >= lo) & (flat <= hi)
    cand = np.flatnonzero(near if allowed is None else near & allowed)
    xyz = origin[None, :] + flat[cand, None].astype(np.float64) * rays.reshape(-1, 3)[cand]
    inside = np.ones(cand.size, bool)
    for axis in range(3):
        c = xyz[:, axis]
        inside &= (c >= box[0, axis]) & (c <= box[1, axis])
    keep = np.flatnonzero(inside)
    if keep.size > n:
        keep = keep[rng.choice(keep.size, size=n, replace=False)]
    else:  # fewer valid than asked: all of them, in a drawn order, then padding
        keep = keep[rng.permutation(keep.size)]
    idx = cand[keep]
    cloud = np.zeros((n, 6), np.float32)
    k = idx.size
    cloud[:k, :3] = xyz[keep]
    cloud[:k, 3:] = rgb.reshape(-1, 3)[idx] * np.float32(1 / 255.0)
    pix = np.full(n, -1, np.int64)
    pix[:k] = idx
    return cloud, pix


def optical_axis(rays: np.ndarray) -> np.ndarray:
    """The unit optical axis of a ray grid (rays are linear in the pixel index, with unit
    component along the axis)."""
    h, w, _ = rays.shape
    du = rays[0, -1] - rays[0, 0]
    dv = rays[-1, 0] - rays[0, 0]
    axis = np.cross(dv, du)
    axis /= np.linalg.norm(axis)
    return axis if np.dot(axis, rays[h // 2, w // 2]) > 0 else -axis


def valid_rows(cloud: np.ndarray) -> np.ndarray:
    """True for real points, False for padding (all-zero rows); any leading axes."""
    return np.any(cloud != 0, axis=-1)


def project(points: np.ndarray, origin: np.ndarray, rays: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The inverse of ``back_project`` for a pinhole camera: ``(row, col, depth)`` of world
    points (M, 3), to the nearest pixel centre. The optical axis and the per-pixel steps are
    recovered from the ray grid itself (rays are linear in the pixel index)."""
    h, w, _ = rays.shape
    fwd = rays.mean(axis=(0, 1))
    # rays = fwd + u(col) * right + v(row) * up, linear in the pixel index
    du = (rays[:, -1] - rays[:, 0]).mean(axis=0) / (w - 1)  # per column
    dv = (rays[-1] - rays[0]).mean(axis=0) / (h - 1)  # per row
    axis = np.cross(dv, du)
    axis /= np.linalg.norm(axis)
    if np.dot(axis, fwd) < 0:
        axis = -axis
    rel = points - origin[None]
    d = rel @ axis
    ray = rel / d[:, None]  # component 1 along the axis, like the grid
    off = ray - rays[0, 0][None]
    col = off @ du / np.dot(du, du)
    row = off @ dv / np.dot(dv, dv)
    return np.rint(row).astype(int), np.rint(col).astype(int), d
