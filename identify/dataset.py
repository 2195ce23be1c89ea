"""Input/output data for identification, and its ``.npz`` file format.

A :class:`Dataset` holds ``u`` (T, n_u) inputs and ``y`` (T, n_y) outputs sampled every ``dt``
seconds, with per-sample episode indices. For the pendulum ``u`` is the applied voltage [V] and
``y`` the state ``[x m, x_dot m/s, theta rad, theta_dot rad/s]``; logged data from any rig fits.

Alignment: ``u[k]`` is held over the k-th sample period, which starts at ``y[k]``; so ``y[k+1]``
follows from ``y[k]`` and ``u[k]`` within an episode.

File format (``.npz``, format version 1): arrays ``u``, ``y``, ``t``, ``episode`` (int64), the
scalars ``dt`` and ``format_version``, the string ``format`` = ``"servo-pendulum-dataset"``, and
``metadata``: a JSON string (preset, parameters, gain, noise settings, seed, falls, ...).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Any, Iterator

import numpy as np

from ._files import read_npz

FORMAT_NAME = "servo-pendulum-dataset"
FORMAT_VERSION = 1


class DatasetFormatError(ValueError):
    """A file is not a servo-pendulum dataset, is corrupt, or has an unsupported version."""


class FallWarning(UserWarning):
    """An episode of a closed-loop collection left the limits and was cut at the fall."""


def _as_2d(name: str, a: Any) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)  # a copy: the dataset owns its arrays
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (T,) or (T, n), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} must be finite; first non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


@dataclass(eq=False)
class Dataset:
    """Sampled input/output data: ``u`` (T, n_u), ``y`` (T, n_y), ``dt`` [s]."""

    u: np.ndarray
    y: np.ndarray
    dt: float
    t: np.ndarray | None = None
    episode: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.u = _as_2d("u", self.u)
        self.y = _as_2d("y", self.y)
        n = len(self.u)
        if len(self.y) != n:
            raise ValueError(f"u and y must have the same number of samples, got {len(self.u)} and {len(self.y)}")
        if n == 0:
            raise ValueError("a dataset needs at least one sample")
        self.dt = float(self.dt)
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.episode is None:
            self.episode = np.zeros(n, dtype=np.int64)
        self.episode = np.array(self.episode, dtype=np.int64)
        if self.episode.shape != (n,):
            raise ValueError(f"episode must have shape ({n},), got {self.episode.shape}")
        if np.any(np.diff(self.episode) < 0):
            raise ValueError("episode indices must be non-decreasing (episodes stored one after another)")
        if self.t is None:
            self.t = np.concatenate([np.arange(s.stop - s.start) * self.dt for s in self._slices()])
        self.t = np.array(self.t, dtype=np.float64)
        if self.t.shape != (n,):
            raise ValueError(f"t must have shape ({n},), got {self.t.shape}")
        self.metadata = dict(self.metadata)

    # Views ------------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.u)

    @property
    def n_episodes(self) -> int:
        return int(len(np.unique(self.episode)))

    def _slices(self) -> list[slice]:
        cuts = np.flatnonzero(np.diff(self.episode)) + 1
        edges = [0, *cuts.tolist(), len(self.episode)]
        return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]

    def episodes(self) -> Iterator["Dataset"]:
        """Each episode as a dataset of its own (copies)."""
        for s in self._slices():
            yield Dataset(self.u[s], self.y[s], self.dt, self.t[s], self.episode[s], self.metadata)

    def __repr__(self) -> str:
        return (
            f"Dataset({len(self)} samples, u {self.u.shape}, y {self.y.shape}, dt={self.dt} s, "
            f"{self.n_episodes} episode(s), preset={self.metadata.get('preset')!r})"
        )

    # Files ------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write the dataset as ``.npz`` (see the module docstring for the format)."""
        with open(path, "wb") as f:
            np.savez(
                f,
                format=np.array(FORMAT_NAME),
                format_version=np.array(FORMAT_VERSION),
                u=self.u,
                y=self.y,
                t=self.t,
                episode=self.episode,
                dt=np.array(self.dt),
                metadata=np.array(json.dumps(self.metadata)),
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Dataset":
        """Read a dataset written by :meth:`save`; raises :class:`DatasetFormatError` otherwise."""
        fields = read_npz(
            path,
            format_name=FORMAT_NAME,
            version=FORMAT_VERSION,
            required={"u", "y", "t", "episode", "dt", "metadata"},
            what="servo-pendulum dataset",
            error=DatasetFormatError,
        )
        try:
            metadata = json.loads(str(fields["metadata"]))
        except ValueError as e:
            raise DatasetFormatError(f"{path}: dataset metadata is not valid JSON: {e}") from e
        try:
            return cls(fields["u"], fields["y"], float(fields["dt"]), fields["t"], fields["episode"], metadata)
        except ValueError as e:
            raise DatasetFormatError(f"{path}: dataset content is invalid: {e}") from e
