"""Planar slider shapes as unions of axis-aligned boxes, in the slider's body frame.

The body frame of every shape sits at the centroid of its footprint (uniform density), x to the
right and y up in the image when θ = 0. The paper's T has its bar on top and its stem pointing
down. Shapes give the signed distance of points to the footprint (vectorized), boundary samples
for contact selection, and the limit-surface constant used by the quasi-static model.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

SLIDER_HEIGHT_M = 0.03175


@dataclass(frozen=True)
class Box2D:
    """An axis-aligned rectangle: centre (cx, cy) and full size (width, height), in metres."""

    cx: float
    cy: float
    width: float
    height: float


@dataclass(frozen=True)
class SliderShape:
    """A slider footprint: a union of boxes whose area centroid is the body-frame origin."""

    name: str
    boxes: tuple[Box2D, ...]
    height: float = SLIDER_HEIGHT_M

    @cached_property
    def _box_array(self) -> np.ndarray:
        return np.array([[b.cx, b.cy, b.width / 2, b.height / 2] for b in self.boxes])

    @property
    def area(self) -> float:
        """Footprint area in m² (boxes must not overlap)."""
        return float(sum(b.width * b.height for b in self.boxes))

    @cached_property
    def bounding_radius(self) -> float:
        """Largest distance from the origin to a point of the footprint."""
        b = self._box_array
        corners = np.concatenate([b[:, :2] + b[:, 2:] * s for s in
                                  (np.array([1, 1]), np.array([1, -1]), np.array([-1, 1]),
                                   np.array([-1, -1]))])
        return float(np.max(np.linalg.norm(corners, axis=1)))

    def signed_distance(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance of body-frame points to the footprint, and the outward normal.

        Args:
            points: (..., 2) points in the body frame.

        Returns:
            (distance (...,), normal (..., 2)): distance is exact outside the footprint and
            negative inside; the normal is the unit direction of increasing distance.
        """
        b = self._box_array
        rel = points[..., None, :] - b[:, :2]  # (..., K, 2)
        q = np.abs(rel) - b[:, 2:]
        outside = np.maximum(q, 0.0)
        out_norm = np.linalg.norm(outside, axis=-1)
        inside = np.minimum(np.max(q, axis=-1), 0.0)
        dist_k = out_norm + inside  # (..., K)
        k = np.argmin(dist_k, axis=-1)
        dist = np.take_along_axis(dist_k, k[..., None], axis=-1)[..., 0]
        rel_k = np.take_along_axis(rel, k[..., None, None].repeat(2, axis=-1), axis=-2)[..., 0, :]
        q_k = np.take_along_axis(q, k[..., None, None].repeat(2, axis=-1), axis=-2)[..., 0, :]
        sign = np.where(rel_k >= 0, 1.0, -1.0)
        out_k = np.maximum(q_k, 0.0)
        out_len = np.linalg.norm(out_k, axis=-1, keepdims=True)
        normal_out = sign * out_k / np.maximum(out_len, 1e-12)
        axis = np.argmax(q_k, axis=-1)
        normal_in = np.zeros_like(q_k)
        np.put_along_axis(normal_in, axis[..., None], 1.0, axis=-1)
        normal_in = normal_in * sign
        normal = np.where(out_len > 1e-12, normal_out, normal_in)
        return dist, normal

    def boundary_samples(self, spacing: float = 0.01, corner_clearance: float = 0.006,
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Points on the footprint's outer boundary with their outward normals.

        Corners are skipped by ``corner_clearance`` (a push there is ill-defined), and so are
        edge parts shared between two boxes.
        """
        points, normals = [], []
        for box in self.boxes:
            hw, hh = box.width / 2, box.height / 2
            for normal, start, end in (
                ((0.0, 1.0), (-hw, hh), (hw, hh)), ((0.0, -1.0), (-hw, -hh), (hw, -hh)),
                ((1.0, 0.0), (hw, -hh), (hw, hh)), ((-1.0, 0.0), (-hw, -hh), (-hw, hh)),
            ):
                length = float(np.hypot(end[0] - start[0], end[1] - start[1]))
                usable = length - 2 * corner_clearance
                if usable <= 0:
                    continue
                n = max(1, int(usable // spacing) + 1)
                t = np.linspace(corner_clearance, length - corner_clearance, n) / length
                seg = np.array(start) + t[:, None] * (np.array(end) - np.array(start))
                seg = seg + np.array([box.cx, box.cy])
                probe = seg + 1e-4 * np.array(normal)
                exposed = self.signed_distance(probe)[0] > 0
                # keep points whose neighbourhood along the edge is exposed too (not a seam)
                points.append(seg[exposed])
                normals.append(np.repeat(np.array([normal]), int(exposed.sum()), axis=0))
        return np.concatenate(points), np.concatenate(normals)

    def area_samples(self, spacing: float = 0.004) -> np.ndarray:
        """A grid of points covering the footprint (for pressure integrals)."""
        pts = []
        for box in self.boxes:
            nx = max(2, int(round(box.width / spacing)))
            ny = max(2, int(round(box.height / spacing)))
            xs = box.cx + (np.arange(nx) + 0.5) / nx * box.width - box.width / 2
            ys = box.cy + (np.arange(ny) + 0.5) / ny * box.height - box.height / 2
            gx, gy = np.meshgrid(xs, ys)
            pts.append(np.stack([gx.ravel(), gy.ravel()], axis=1))
        return np.concatenate(pts)

    def limit_surface_radius(self, center_of_friction: np.ndarray) -> float:
        """c = m_max / f_max of the ellipsoidal limit surface for uniform pressure.

        ``center_of_friction`` is where the support force acts (the CoM for uniform pressure).
        """
        pts = self.area_samples()
        return float(np.mean(np.linalg.norm(pts - center_of_friction, axis=1)))

    def corners(self) -> np.ndarray:
        """All box corners (K·4, 2) in the body frame."""
        b = self._box_array
        offsets = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
        return (b[:, None, :2] + offsets[None] * b[:, None, 2:]).reshape(-1, 2)


def _centred(name: str, boxes: list[Box2D]) -> SliderShape:
    area = sum(b.width * b.height for b in boxes)
    cx = sum(b.cx * b.width * b.height for b in boxes) / area
    cy = sum(b.cy * b.width * b.height for b in boxes) / area
    moved = tuple(Box2D(b.cx - cx, b.cy - cy, b.width, b.height) for b in boxes)
    return SliderShape(name=name, boxes=moved)


# The paper's T: bar 0.1651 × 0.04064, stem 0.04064 × 0.12446 whose centre is 0.08255 below
# the bar's centre.
_BAR_W, _BAR_H, _STEM_W, _STEM_H, _STEM_DROP = 0.1651, 0.04064, 0.04064, 0.12446, 0.08255

SHAPES: dict[str, SliderShape] = {
    "T": _centred("T", [Box2D(0, 0, _BAR_W, _BAR_H), Box2D(0, -_STEM_DROP, _STEM_W, _STEM_H)]),
    # Six other sliders of similar size (the paper's object shift; none is a T).
    "square": _centred("square", [Box2D(0, 0, 0.11, 0.11)]),
    "bar": _centred("bar", [Box2D(0, 0, 0.1651, 0.05)]),
    "L": _centred("L", [Box2D(0, 0, 0.04064, 0.1651),
                        Box2D(0.0508 + 0.02032, -0.0622, 0.1016, 0.04064)]),
    "plus": _centred("plus", [Box2D(0, 0, 0.1524, 0.04064), Box2D(0, 0.0559, 0.04064, 0.0711),
                              Box2D(0, -0.0559, 0.04064, 0.0711)]),
    "U": _centred("U", [Box2D(0, -0.0508, 0.1524, 0.04064),
                        Box2D(-0.0559, 0.0102, 0.04064, 0.0813),
                        Box2D(0.0559, 0.0102, 0.04064, 0.0813)]),
    "Z": _centred("Z", [Box2D(-0.0406, 0.0508, 0.1016, 0.04064), Box2D(0, 0, 0.04064, 0.0610),
                        Box2D(0.0406, -0.0508, 0.1016, 0.04064)]),
}
OTHER_SHAPES: tuple[str, ...] = ("square", "bar", "L", "plus", "U", "Z")


def get_shape(name: str) -> SliderShape:
    """The slider shape called ``name``; lists the choices when unknown."""
    try:
        return SHAPES[name]
    except KeyError:
        raise ValueError(f"object: unknown slider shape {name!r}; "
                         f"known: {', '.join(SHAPES)}") from None
