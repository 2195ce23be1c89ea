"""Headless drawing of the cart and pendulum into an RGB array (numpy only, no pygame)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import overload

import numpy as np

WIDTH, HEIGHT = 600, 400
_BACKGROUND = np.array([255, 255, 255], np.uint8)
_TRACK = np.array([60, 60, 60], np.uint8)
_LIMIT = np.array([200, 60, 60], np.uint8)
_CART = np.array([40, 40, 40], np.uint8)
_POLE = np.array([202, 152, 101], np.uint8)
_BOB = np.array([129, 132, 203], np.uint8)
_VOLT = np.array([60, 140, 60], np.uint8)

_ys, _xs = np.mgrid[0:HEIGHT, 0:WIDTH]


def _fill_rect(img: np.ndarray, x0: float, y0: float, x1: float, y1: float, color: np.ndarray) -> None:
    xa, xb = sorted((int(round(x0)), int(round(x1))))
    ya, yb = sorted((int(round(y0)), int(round(y1))))
    img[max(ya, 0) : max(min(yb, HEIGHT), 0), max(xa, 0) : max(min(xb, WIDTH), 0)] = color


def _thick_line(img: np.ndarray, p: tuple[float, float], q: tuple[float, float], width: float, color) -> None:
    (px, py), (qx, qy) = p, q
    xa, xb = int(max(min(px, qx) - width, 0)), int(min(max(px, qx) + width + 1, WIDTH))
    ya, yb = int(max(min(py, qy) - width, 0)), int(min(max(py, qy) + width + 1, HEIGHT))
    if xa >= xb or ya >= yb:
        return
    xs, ys = _xs[ya:yb, xa:xb], _ys[ya:yb, xa:xb]
    dx, dy = qx - px, qy - py
    t = np.clip(((xs - px) * dx + (ys - py) * dy) / max(dx * dx + dy * dy, 1e-12), 0.0, 1.0)
    d2 = (xs - px - t * dx) ** 2 + (ys - py - t * dy) ** 2
    img[ya:yb, xa:xb][d2 <= (width / 2) ** 2] = color


def _disk(img: np.ndarray, cx: float, cy: float, radius: float, color) -> None:
    _thick_line(img, (cx, cy), (cx, cy), 2 * radius, color)


def draw(state: np.ndarray, x_limit: float, length_m: float, voltage: float, max_voltage: float) -> np.ndarray:
    """An (HEIGHT, WIDTH, 3) uint8 frame of the state ``[x m, x_dot, theta rad, theta_dot]``.

    The view spans 2.4 x ``x_limit`` horizontally (1.2 m if the limit is infinite); a green bar
    under the track shows the applied voltage as a fraction of ``max_voltage``.
    """
    img = np.empty((HEIGHT, WIDTH, 3), np.uint8)
    img[:] = _BACKGROUND
    span = 2.4 * (x_limit if np.isfinite(x_limit) else 0.5)
    scale = WIDTH / span  # pixels per metre
    track_y = HEIGHT * 0.7
    x, _, theta, _ = (float(v) for v in state)
    _fill_rect(img, 0, track_y - 1, WIDTH, track_y + 1, _TRACK)
    if np.isfinite(x_limit):
        for side in (-1, 1):
            px = WIDTH / 2 + side * x_limit * scale
            _fill_rect(img, px - 1, track_y - 25, px + 1, track_y + 10, _LIMIT)
    cx = WIDTH / 2 + x * scale
    cart_w, cart_h = 50.0, 30.0
    _fill_rect(img, cx - cart_w / 2, track_y - cart_h / 2, cx + cart_w / 2, track_y + cart_h / 2, _CART)
    pole_px = min(max(length_m * scale, 40.0), HEIGHT * 0.6)
    tip = (cx + pole_px * np.sin(theta), track_y - pole_px * np.cos(theta))
    _thick_line(img, (cx, track_y), tip, 8.0, _POLE)
    _disk(img, tip[0], tip[1], 10.0, _BOB)
    _disk(img, cx, track_y, 4.0, _BOB)
    if np.isfinite(max_voltage) and max_voltage > 0:
        frac = float(np.clip(voltage / max_voltage, -1.0, 1.0))
        _fill_rect(img, WIDTH / 2, HEIGHT - 30, WIDTH / 2 + frac * WIDTH * 0.4, HEIGHT - 20, _VOLT)
    return img


class Frames(Sequence[np.ndarray]):
    """A vector env's frames, one per sub-env, each drawn by ``draw(i)`` when first read and then
    kept: ``len`` is ``num_envs`` as Gymnasium's vector wrappers expect, and code that reads one
    frame of a thousand-env batch pays for one."""

    def __init__(self, draw: Callable[[int], np.ndarray], n: int) -> None:
        self._draw, self._n = draw, n
        self._drawn: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return self._n

    @overload
    def __getitem__(self, index: int) -> np.ndarray: ...

    @overload
    def __getitem__(self, index: slice) -> tuple[np.ndarray, ...]: ...

    def __getitem__(self, index: int | slice) -> np.ndarray | tuple[np.ndarray, ...]:
        if isinstance(index, slice):
            return tuple(self[i] for i in range(*index.indices(self._n)))
        i = range(self._n)[index]  # IndexError and negative indices as a tuple has them
        if i not in self._drawn:
            self._drawn[i] = self._draw(i)
        return self._drawn[i]

    def __repr__(self) -> str:
        return f"Frames({self._n} sub-envs, {len(self._drawn)} drawn)"
