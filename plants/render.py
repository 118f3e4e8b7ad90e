"""Rollouts of MuJoCo plants as videos (MP4/GIF through imageio) and frame strips (PNG)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ._mujoco import MujocoPlant

__all__ = ["frame_strip", "save_video"]


def save_video(plant: MujocoPlant, X: NDArray[np.float64], path: str | os.PathLike[str], *, width: int = 480,
               height: int = 360, fps: float | None = None, reference: NDArray[np.float64] | None = None) -> Path:
    """Render every state of X (T+1, nx) and write an ``.mp4`` (imageio-ffmpeg) or ``.gif``.

    ``reference`` (T+1, nx): each frame shows the rollout (left) next to the reference (right).
    """
    import imageio.v2 as imageio

    path = Path(path)
    X = np.asarray(X, dtype=np.float64)
    if reference is not None:
        reference = np.asarray(reference, dtype=np.float64)
        if reference.shape != X.shape:
            raise ValueError(f"reference has shape {reference.shape}, the rollout {X.shape}")
        frames = [np.hstack([plant.render(x, width=width, height=height), plant.render(r, width=width, height=height)])
                  for x, r in zip(X, reference)]
    else:
        frames = [plant.render(x, width=width, height=height) for x in X]
    fps = fps or 1.0 / plant.dt
    if path.suffix.lower() == ".gif":
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    elif path.suffix.lower() == ".mp4":
        imageio.mimsave(path, frames, fps=fps, macro_block_size=1)
    else:
        raise ValueError(f"unsupported video format {path.suffix!r}; use .mp4 or .gif")
    return path


def frame_strip(plant: MujocoPlant, X: NDArray[np.float64], path: str | os.PathLike[str], *, n_frames: int = 6,
                width: int = 240, height: int = 180) -> Path:
    """A PNG with ``n_frames`` evenly spaced frames of the rollout side by side."""
    import imageio.v2 as imageio

    idx = np.linspace(0, X.shape[0] - 1, n_frames).round().astype(int)
    strip = np.concatenate([plant.render(X[i], width=width, height=height) for i in idx], axis=1)
    path = Path(path)
    imageio.imwrite(path, strip)
    return path
