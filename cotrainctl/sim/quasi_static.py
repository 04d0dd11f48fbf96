"""Quasi-static pusher-slider model with an ellipsoidal limit surface (numpy, vectorized).

The slider moves only when the (kinematic, cylindrical) pusher is in contact and pushes into
it. Its body twist follows the ellipsoidal limit-surface approximation (Goyal et al.; Lynch et
al. 1992): ``V ∝ A·w`` with ``A = diag(1, 1, 1/c²)`` about the centre of friction, where ``w``
is the contact wrench and ``c = m_max / f_max``. The contact force lies inside the pusher-slider
friction cone: sticking when the force that makes the contact point follow the pusher does,
otherwise sliding on the cone edge. Table friction only scales forces, so quasi-statically it
does not change the motion.

Every function takes a leading batch dimension ``B`` so that a planner can roll out hundreds of
candidate pushes at once (≈0.3 µs per environment per substep).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cotrainctl.sim.geometry import SliderShape

#: largest pusher displacement per substep; contact is resolved at this resolution
SUBSTEP_M = 0.001


@dataclass(frozen=True)
class QuasiStaticModel:
    """Parameters of one pusher-slider system.

    Attributes:
        shape: the slider footprint (body frame at the footprint's centroid).
        pusher_radius: cylinder radius in metres.
        mu_pusher: pusher-slider friction coefficient.
        center_of_friction: body-frame point where the support force acts (the CoM).
    """

    shape: SliderShape
    pusher_radius: float
    mu_pusher: float
    center_of_friction: tuple[float, float] = (0.0, 0.0)

    @cached_property
    def limit_surface_c(self) -> float:
        """c = m_max / f_max for uniform pressure about the centre of friction."""
        return self.shape.limit_surface_radius(np.asarray(self.center_of_friction))

    def step(self, slider: np.ndarray, pusher: np.ndarray, pusher_next: np.ndarray,
             ) -> np.ndarray:
        """Move the pusher in a straight line and return the slider poses after the move.

        Args:
            slider: (B, 3) or (3,) slider poses x, y, θ (world frame).
            pusher: (B, 2) or (2,) pusher centres before the move.
            pusher_next: same shape, pusher centres after the move.

        Returns:
            The new slider poses, same shape as ``slider``.
        """
        single = slider.ndim == 1
        s = np.atleast_2d(np.asarray(slider, dtype=float)).copy()
        p0 = np.atleast_2d(np.asarray(pusher, dtype=float))
        p1 = np.atleast_2d(np.asarray(pusher_next, dtype=float))
        p0, p1 = np.broadcast_to(p0, (len(s), 2)), np.broadcast_to(p1, (len(s), 2))
        move = np.linalg.norm(p1 - p0, axis=1)
        # rows whose pusher cannot reach the slider during this move stay put (cheap free moves)
        active = self._clearance(s, p0) <= move + 1e-6
        if np.any(active):
            sa, a0, a1 = s[active], p0[active], p1[active]
            n_sub = max(1, int(np.ceil(np.max(move[active]) / SUBSTEP_M)))
            for k in range(1, n_sub + 1):
                prev = a0 + (a1 - a0) * ((k - 1) / n_sub)
                now = a0 + (a1 - a0) * (k / n_sub)
                sa = self.substep(sa, prev, now)
            s[active] = sa
        return s[0] if single else s

    def _clearance(self, slider: np.ndarray, pusher: np.ndarray) -> np.ndarray:
        """Gap between pusher surface and slider (negative when overlapping), shape (B,)."""
        return self.shape.signed_distance(to_body(slider, pusher))[0] - self.pusher_radius

    def rollout(self, slider: np.ndarray, pusher_path: np.ndarray) -> np.ndarray:
        """Slider poses along a pusher path.

        Args:
            slider: (B, 3) initial slider poses.
            pusher_path: (B, T, 2) pusher positions; the slider starts at ``pusher_path[:, 0]``.

        Returns:
            (B, T, 3) slider poses after each path point (index 0 is the initial pose).
        """
        out = np.empty((*pusher_path.shape[:2], 3))
        s = np.asarray(slider, dtype=float).copy()
        out[:, 0] = s
        for t in range(1, pusher_path.shape[1]):
            s = self.step(s, pusher_path[:, t - 1], pusher_path[:, t])
            out[:, t] = s
        return out

    def substep(self, slider: np.ndarray, pusher_prev: np.ndarray, pusher_now: np.ndarray,
                ) -> np.ndarray:
        """One small pusher move (≤ a few mm): resolve contact, return new (B, 3) poses."""
        theta = slider[:, 2]
        cos, sin = np.cos(theta), np.sin(theta)
        rel = pusher_now - slider[:, :2]
        q = np.stack([cos * rel[:, 0] + sin * rel[:, 1], -sin * rel[:, 0] + cos * rel[:, 1]], 1)
        d_world = pusher_now - pusher_prev
        d = np.stack([cos * d_world[:, 0] + sin * d_world[:, 1],
                      -sin * d_world[:, 0] + cos * d_world[:, 1]], 1)
        sd, normal = self.shape.signed_distance(q)
        penetration = self.pusher_radius - sd
        touching = penetration > 0
        if not np.any(touching):
            return slider
        twist = self._twist(q, normal, d, penetration)
        twist[~touching] = 0.0
        return _integrate(slider, twist, np.asarray(self.center_of_friction))

    def _twist(self, q: np.ndarray, normal: np.ndarray, d: np.ndarray, penetration: np.ndarray,
               ) -> np.ndarray:
        """Body twist displacement (dx, dy, dθ) about the centre of friction."""
        cof = np.asarray(self.center_of_friction)
        inward = -normal
        tangent = np.stack([-inward[:, 1], inward[:, 0]], 1)
        contact = q - normal * (self.pusher_radius - penetration)[:, None]
        r = contact - cof
        c2 = self.limit_surface_c ** 2
        # contact-point motion per unit force: M = J A Jᵀ with J = [[1, 0, -r_y], [0, 1, r_x]]
        m11 = 1.0 + r[:, 1] ** 2 / c2
        m22 = 1.0 + r[:, 0] ** 2 / c2
        m12 = -r[:, 0] * r[:, 1] / c2
        d_normal = np.maximum(penetration, 0.0)
        d_tangent = np.sum(d * tangent, axis=1)
        want = inward * d_normal[:, None] + tangent * d_tangent[:, None]
        det = m11 * m22 - m12 ** 2
        f = np.stack([(m22 * want[:, 0] - m12 * want[:, 1]) / det,
                      (m11 * want[:, 1] - m12 * want[:, 0]) / det], 1)
        f_n = np.sum(f * inward, axis=1)
        f_t = np.sum(f * tangent, axis=1)
        sliding = np.abs(f_t) > self.mu_pusher * np.maximum(f_n, 0.0)
        if np.any(sliding):
            edge = inward + tangent * (self.mu_pusher * np.sign(f_t))[:, None]
            moved = np.stack([m11 * edge[:, 0] + m12 * edge[:, 1],
                              m12 * edge[:, 0] + m22 * edge[:, 1]], 1)
            scale = d_normal / np.maximum(np.sum(moved * inward, axis=1), 1e-9)
            f = np.where(sliding[:, None], edge * scale[:, None], f)
        torque = r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0]
        return np.stack([f[:, 0], f[:, 1], torque / c2], 1)


def to_body(slider: np.ndarray, points: np.ndarray) -> np.ndarray:
    """World points (B, 2) in the body frames of slider poses (B, 3)."""
    theta = slider[..., 2]
    cos, sin = np.cos(theta), np.sin(theta)
    rel = points - slider[..., :2]
    return np.stack([cos * rel[..., 0] + sin * rel[..., 1], -sin * rel[..., 0] + cos * rel[..., 1]],
                    -1)


def _integrate(slider: np.ndarray, twist: np.ndarray, cof: np.ndarray) -> np.ndarray:
    """Apply a body twist about the centre of friction to world poses."""
    theta = slider[:, 2]
    cos, sin = np.cos(theta), np.sin(theta)
    cof_world = slider[:, :2] + np.stack([cos * cof[0] - sin * cof[1],
                                          sin * cof[0] + cos * cof[1]], 1)
    cof_world = cof_world + np.stack([cos * twist[:, 0] - sin * twist[:, 1],
                                      sin * twist[:, 0] + cos * twist[:, 1]], 1)
    new_theta = theta + twist[:, 2]
    cn, sn = np.cos(new_theta), np.sin(new_theta)
    origin = cof_world - np.stack([cn * cof[0] - sn * cof[1], sn * cof[0] + cn * cof[1]], 1)
    return np.concatenate([origin, new_theta[:, None]], axis=1)


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angle wrapped to (−π, π]."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi
