"""Pictures the dashboard shows, drawn with OpenCV from frozen data (pure functions: arrays in, RGB out).

* :func:`annotate` -- a camera image with its detections: blob outlines, centroids, lost-left / lost-right
  markers (3.12.1) and target centroids;
* :func:`projection_image` -- the state space on two features with the greedy action per cell (Fig. 3.7);
* :func:`image_space_image` -- the bottom modules' goal states over an image space (Figs. 4.8, 4.9);
* :func:`bars_image`, :func:`timeline_image` -- activations as bars and as a scrolling timeline (Fig. 4.10).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from lab.sense.vision import Blob

OBJECT_COLORS = {"ball": (255, 150, 0), "goal": (0, 200, 255)}
TARGET_COLOR = (255, 40, 200)
# one colour per action (7 primitives + the goal-directed action G of 3.10), RGB
ACTION_COLORS = np.array([
    (31, 119, 180), (44, 160, 44), (255, 127, 14), (148, 103, 189), (140, 86, 75), (227, 119, 194),
    (127, 127, 127), (214, 39, 40), (188, 189, 34), (23, 190, 207)], np.uint8)


def _font(img: np.ndarray, text: str, org: tuple[int, int], color: tuple[int, int, int], scale: float = 0.4,
          thickness: int = 1) -> None:
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    x, y = org
    cv2.rectangle(img, (x - 2, y - h - 2), (x + w + 2, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, color, thickness, cv2.LINE_AA)


def annotate(image: np.ndarray, blobs: Mapping[str, Blob], targets: Mapping[str, tuple[float, float]] | None = None,
             scale: int = 2) -> np.ndarray:
    """A copy of a camera image, enlarged ``scale`` times, with outlines, centroids and lost markers drawn.

    ``targets`` maps an object name to a normalised target centroid (x, y) in [0, 1]^2 (drawn as a cross).
    """
    h, w = image.shape[:2]
    out = cv2.resize(image, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    row = 0
    for obj, b in blobs.items():
        color = OBJECT_COLORS.get(obj, (255, 255, 255))
        if b.seen:
            if b.contour is not None and len(b.contour) > 1:
                pts = ((b.contour.astype(np.float64) + 0.5) * scale).astype(np.int32)
                cv2.polylines(out, [pts], True, color, 1, cv2.LINE_8)
            c = (int(round((b.cx + 0.5) * scale)), int(round((b.cy + 0.5) * scale)))
            cv2.drawMarker(out, c, (0, 0, 0), cv2.MARKER_CROSS, 13, 4)
            cv2.drawMarker(out, c, color, cv2.MARKER_CROSS, 11, 2)
        elif b.lost:
            # an arrow at the edge the object left by, and a label
            y = 14 + 18 * row
            if b.lost < 0:
                cv2.arrowedLine(out, (34, y), (4, y), color, 2, tipLength=0.4)
                _font(out, f"{obj} lost L", (38, y + 4), color)
            else:
                W = out.shape[1]
                cv2.arrowedLine(out, (W - 34, y), (W - 4, y), color, 2, tipLength=0.4)
                _font(out, f"{obj} lost R", (W - 38 - cv2.getTextSize(f"{obj} lost R", cv2.FONT_HERSHEY_SIMPLEX,
                                                                     0.4, 1)[0][0], y + 4), color)
            row += 1
    for obj, (x, y) in (targets or {}).items():
        c = (int(round(x * w * scale)), int(round(y * h * scale)))
        cv2.drawMarker(out, c, (0, 0, 0), cv2.MARKER_TILTED_CROSS, 17, 4)
        cv2.drawMarker(out, c, TARGET_COLOR, cv2.MARKER_TILTED_CROSS, 15, 2)
        _font(out, f"target {obj}", (min(c[0] + 8, out.shape[1] - 70), max(c[1] - 6, 10)), TARGET_COLOR)
    return out


def state_boundaries(state: np.ndarray) -> np.ndarray:
    """Cells (ny, nx) whose state differs from their right or lower neighbour: the state borders of Fig. 3.7."""
    edge = np.zeros(state.shape, bool)
    edge[:, :-1] |= state[:, :-1] != state[:, 1:]
    edge[:-1, :] |= state[:-1, :] != state[1:, :]
    return edge


def projection_image(action: np.ndarray, state: np.ndarray, current_state: int | None, cell: int = 4) -> np.ndarray:
    """Fig. 3.7: each grid cell coloured by its greedy action, state borders in black, the cells of the current
    state outlined in white. Arrays are (ny, nx) with y increasing upward (row 0 at the bottom)."""
    a = np.asarray(action, int)
    rgb = ACTION_COLORS[np.mod(a, len(ACTION_COLORS))]
    rgb[state_boundaries(state)] = (0, 0, 0)
    if current_state is not None:
        here = state == current_state
        ring = here & ~_erode(here)
        rgb[ring] = (255, 255, 255)
    img = np.repeat(np.repeat(rgb[::-1], cell, axis=0), cell, axis=1)  # y up: flip rows
    return np.ascontiguousarray(img)


def _erode(mask: np.ndarray) -> np.ndarray:
    m = mask.copy()
    m[1:, :] &= mask[:-1, :]
    m[:-1, :] &= mask[1:, :]
    m[:, 1:] &= mask[:, :-1]
    m[:, :-1] &= mask[:, 1:]
    return m


def image_space_image(grid: tuple[int, int], goal_xy: np.ndarray, module_ids: np.ndarray,
                      current_xy: tuple[float, float] | None, target_xy: tuple[float, float] | None = None,
                      active: Sequence[int] = (), size: tuple[int, int] = (320, 240)) -> np.ndarray:
    """Figs. 4.8, 4.9: the representative-state grid of an image space, each bottom module's goal state as a
    labelled dot (active modules filled red), the current situation as a cross and the target as a star."""
    W, H = size
    img = np.full((H, W, 3), 245, np.uint8)
    nx, ny = grid
    for i in range(nx + 1):
        x = int(round(i * (W - 1) / nx))
        cv2.line(img, (x, 0), (x, H - 1), (215, 215, 215), 1)
    for j in range(ny + 1):
        y = int(round(j * (H - 1) / ny))
        cv2.line(img, (0, y), (W - 1, y), (215, 215, 215), 1)
    act = set(int(a) for a in active)
    for (gx, gy), mid in zip(np.asarray(goal_xy, float).reshape(-1, 2), np.asarray(module_ids).ravel(),
                             strict=False):
        c = (int(round(gx * (W - 1))), int(round(gy * (H - 1))))
        on = int(mid) in act
        cv2.circle(img, c, 6, (220, 30, 30) if on else (40, 90, 200), -1 if on else 2, cv2.LINE_AA)
        cv2.putText(img, str(int(mid)), (c[0] + 7, c[1] - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (30, 30, 30), 1,
                    cv2.LINE_AA)
    if current_xy is not None and np.all(np.isfinite(current_xy)):
        c = (int(round(current_xy[0] * (W - 1))), int(round(current_xy[1] * (H - 1))))
        cv2.drawMarker(img, c, (0, 150, 0), cv2.MARKER_CROSS, 16, 2)
    if target_xy is not None:
        c = (int(round(target_xy[0] * (W - 1))), int(round(target_xy[1] * (H - 1))))
        cv2.drawMarker(img, c, TARGET_COLOR, cv2.MARKER_STAR, 18, 2)
    return img


def bars_image(values: np.ndarray, labels: Sequence[str], highlight: int | None = None, vmax: float = 1.0,
               size: tuple[int, int] = (320, 90)) -> np.ndarray:
    """Activations as vertical bars in [0, vmax], one per module; the highlighted bar red."""
    W, H = size
    img = np.full((H, W, 3), 250, np.uint8)
    v = np.clip(np.nan_to_num(np.asarray(values, float)) / vmax, 0.0, 1.0)
    n = max(len(v), 1)
    bw = max(2, (W - 4) // n)
    base = H - 14
    for i, x in enumerate(v):
        x0 = 2 + i * bw
        top = int(round(base - x * (base - 4)))
        color = (220, 30, 30) if highlight is not None and i == highlight else (60, 110, 200)
        cv2.rectangle(img, (x0, top), (x0 + bw - 2, base), color, -1)
        if bw >= 12 and i < len(labels):
            cv2.putText(img, labels[i], (x0, H - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.3, (30, 30, 30), 1, cv2.LINE_AA)
    cv2.line(img, (0, base), (W - 1, base), (120, 120, 120), 1)
    return img


def timeline_image(history: np.ndarray, row_height: int = 6, width: int = 320) -> np.ndarray:
    """A scrolling timeline (Fig. 4.10): rows = modules, columns = the last samples (oldest left), darker =
    more active. ``history`` is (samples, modules) in [0, 1] (NaN: the module did not exist yet)."""
    h = np.asarray(history, float)
    if h.ndim != 2 or h.size == 0:
        return np.full((row_height, width, 3), 250, np.uint8)
    h = h[-width:]
    v = np.clip(np.nan_to_num(h, nan=0.0), 0.0, 1.0).T  # (modules, samples)
    grey = (250 - 210 * v).astype(np.uint8)
    rgb = np.stack([grey, grey, np.maximum(grey, 120 * (1 - v)).astype(np.uint8)], axis=-1)
    rgb[np.isnan(h.T)] = (255, 255, 255)
    img = np.full((v.shape[0], width, 3), 255, np.uint8)
    img[:, width - v.shape[1]:] = rgb
    return np.ascontiguousarray(np.repeat(img, row_height, axis=0))
