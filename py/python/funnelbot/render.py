"""Numpy drawing of one frame: the arm (solid), the reference pose (thin) and a funnel gauge per joint."""

from __future__ import annotations

import numpy as np

BG = np.array([250, 250, 250], np.uint8)
ARM = np.array([40, 70, 160], np.uint8)
REF = np.array([230, 120, 40], np.uint8)
FUNNEL = np.array([200, 200, 200], np.uint8)
MARK_OK = np.array([30, 150, 60], np.uint8)
MARK_BAD = np.array([210, 30, 30], np.uint8)


def _line(img: np.ndarray, p0: np.ndarray, p1: np.ndarray, color: np.ndarray, width: int) -> None:
    n = int(max(abs(p1[0] - p0[0]), abs(p1[1] - p0[1]))) + 2
    h, w = img.shape[:2]
    r = width // 2
    for s in np.linspace(0.0, 1.0, n):
        x, y = (p0 + s * (p1 - p0)).round().astype(int)
        img[max(0, y - r) : min(h, y + r + 1), max(0, x - r) : min(w, x + r + 1)] = color


def _rect(img: np.ndarray, x0: int, y0: int, x1: int, y1: int, color: np.ndarray) -> None:
    h, w = img.shape[:2]
    img[max(0, min(y0, y1)) : min(h, max(y0, y1) + 1), max(0, min(x0, x1)) : min(w, max(x0, x1) + 1)] = color


def _tip(length: tuple[float, float], q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and tip (m); angles from the vertical (forward kinematics (53))."""
    elbow = np.array([length[0] * np.sin(q[0]), length[0] * np.cos(q[0])])
    tip = elbow + np.array([length[1] * np.sin(q[0] + q[1]), length[1] * np.cos(q[0] + q[1])])
    return elbow, tip


def draw_frame(
    size: tuple[int, int],
    length: tuple[float, float],
    q: np.ndarray,
    qd: np.ndarray,
    e: np.ndarray,
    bound: np.ndarray,
) -> np.ndarray:
    """H×W×3 uint8: the arm in the left square, two vertical funnel gauges on the right."""
    h, w = size
    img = np.empty((h, w, 3), np.uint8)
    img[:] = BG
    side = min(h, int(w * 0.66))
    reach = length[0] + length[1]
    scale = 0.45 * side / reach
    base = np.array([side / 2.0, h / 2.0])

    def px(p: np.ndarray) -> np.ndarray:
        return base + scale * np.array([p[0], -p[1]])

    q = np.nan_to_num(np.asarray(q, float))
    qd = np.nan_to_num(np.asarray(qd, float))
    for pose, color, width in ((qd, REF, 1), (q, ARM, 5)):
        elbow, tip = _tip(length, pose)
        _line(img, px(np.zeros(2)), px(elbow), color, width)
        _line(img, px(elbow), px(tip), color, width)
    _rect(img, int(base[0]) - 3, int(base[1]) - 3, int(base[0]) + 3, int(base[1]) + 3, np.zeros(3, np.uint8))
    # Gauges: the funnel spans the bar; the marker is e/F (clipped to ±1.2 of the bar).
    gx0 = side + 10
    gw = max(4, (w - gx0 - 10) // 2 - 10)
    top, bottom = int(0.1 * h), int(0.9 * h)
    mid = (top + bottom) // 2
    half = (bottom - top) / 2.0 / 1.2
    for i in range(2):
        x0 = gx0 + i * (gw + 20)
        _rect(img, x0, int(mid - half), x0 + gw, int(mid + half), FUNNEL)
        _rect(img, x0, mid, x0 + gw, mid, np.full(3, 120, np.uint8))
        ratio = float(np.clip(np.nan_to_num(e[i] / bound[i]) if bound[i] > 0 else 0.0, -1.2, 1.2))
        y = int(mid - ratio * half)
        _rect(img, x0 - 3, y - 2, x0 + gw + 3, y + 2, MARK_OK if abs(ratio) < 1.0 else MARK_BAD)
    return img
