"""A small vectorised 2-D rasteriser for the CasADi plants' ``render_mode="rgb_array"`` frames.

Scenes are lists of primitives in world coordinates [m]: capsules (a segment with a radius),
disks and axis-aligned boxes, drawn in order with a signed-distance test on the pixel grid (numpy
only; no display, no matplotlib). Each plant has a ``*_scene(plant, x)`` function.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["Box", "Capsule", "Disk", "Frame", "ball_balancer_scene", "cartpole_scene", "qube_scene", "rasterize"]

RGB = tuple[int, int, int]


@dataclass(frozen=True)
class Capsule:
    """Segment a-b with radius r."""

    a: tuple[float, float]
    b: tuple[float, float]
    r: float
    color: RGB


@dataclass(frozen=True)
class Disk:
    """Disk at c with radius r."""

    c: tuple[float, float]
    r: float
    color: RGB


@dataclass(frozen=True)
class Box:
    """Axis-aligned box with centre c and half sizes h."""

    c: tuple[float, float]
    h: tuple[float, float]
    color: RGB


@dataclass(frozen=True)
class Frame:
    """The world window [x0, x1] × [y0, y1] shown in the image."""

    x0: float
    x1: float
    y0: float
    y1: float


def rasterize(prims: Sequence[Capsule | Disk | Box], frame: Frame, width: int = 400, height: int = 300,
              background: RGB = (250, 250, 250)) -> NDArray[np.uint8]:
    """An (height, width, 3) uint8 image of the primitives (later ones on top)."""
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = background
    xs = frame.x0 + (np.arange(width) + 0.5) * (frame.x1 - frame.x0) / width
    ys = frame.y1 - (np.arange(height) + 0.5) * (frame.y1 - frame.y0) / height
    X, Y = np.meshgrid(xs, ys)
    for p in prims:
        if isinstance(p, Disk):
            m = (X - p.c[0]) ** 2 + (Y - p.c[1]) ** 2 <= p.r**2
        elif isinstance(p, Box):
            m = (np.abs(X - p.c[0]) <= p.h[0]) & (np.abs(Y - p.c[1]) <= p.h[1])
        else:
            ax, ay = p.a
            dx, dy = p.b[0] - ax, p.b[1] - ay
            L2 = dx * dx + dy * dy
            s = np.clip(((X - ax) * dx + (Y - ay) * dy) / L2, 0.0, 1.0) if L2 > 0 else np.zeros_like(X)
            m = (X - ax - s * dx) ** 2 + (Y - ay - s * dy) ** 2 <= p.r**2
        img[m] = p.color
    return img


_DARK, _BLUE, _ORANGE, _GREY, _RED = (40, 40, 40), (45, 110, 190), (230, 140, 40), (170, 170, 170), (200, 50, 50)


def cartpole_scene(p: float, theta: float, length: float, track: float) -> tuple[list, Frame]:
    """A cart at p on a track of half length ``track``; the pole (θ = 0 hanging down) of full ``length``."""
    tip = (p + length * math.sin(theta), -length * math.cos(theta))
    half = max(track, abs(p) + 0.3, 1.2 * length + 0.2)
    frame = Frame(-half, half, -0.75 * half, 0.75 * half)
    return ([Capsule((-track, -0.02), (track, -0.02), 0.01, _GREY), Box((p, 0.0), (0.12 * length + 0.04, 0.04), _DARK),
             Capsule((p, 0.0), tip, 0.025 * max(length, 0.3), _ORANGE), Disk((p, 0.0), 0.02, _RED)], frame)


def qube_scene(theta: float, alpha: float, Lr: float, Lp: float) -> tuple[list, Frame]:
    """Front view: the arm (θ) projected on the image plane, the pendulum (α = 0 hanging down) from its tip."""
    arm = (Lr * math.sin(theta), 0.0)
    tip = (arm[0] + Lp * math.sin(alpha) * math.cos(theta), -Lp * math.cos(alpha))
    s = 1.3 * (Lr + Lp)
    return ([Box((0.0, -0.6 * s), (0.25 * s, 0.15 * s), _GREY), Capsule((0.0, -0.45 * s), (0.0, 0.0), 0.02 * s, _DARK),
             Capsule((0.0, 0.0), arm, 0.03 * s, _BLUE), Capsule(arm, tip, 0.025 * s, _ORANGE),
             Disk(arm, 0.03 * s, _RED)], Frame(-s, s, -0.75 * s, 0.75 * s))


def ball_balancer_scene(x: float, y: float, plate_half: float = 0.15) -> tuple[list, Frame]:
    """Top view: the square plate and the ball."""
    s = 1.25 * plate_half
    return ([Box((0.0, 0.0), (plate_half, plate_half), _GREY), Capsule((-plate_half, 0), (plate_half, 0), 0.002, _DARK),
             Capsule((0, -plate_half), (0, plate_half), 0.002, _DARK), Disk((x, y), 0.02, _BLUE)],
            Frame(-s * 4 / 3, s * 4 / 3, -s, s))
