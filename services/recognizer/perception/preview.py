"""Draw the 8-node graph (and the detector's box) onto a frame, to see what perception made of it."""

from __future__ import annotations

import cv2
import numpy as np

from shared.layout import FRAME_LAYOUT

_NODE_BGR = [(255, 200, 0)] * 7 + [(0, 215, 255)]
_EDGE_BGR = (240, 240, 240)
_BOX_BGR = (0, 215, 255)


def draw_graph(
    image: np.ndarray,
    nodes: np.ndarray,
    object_box: tuple[float, float, float, float] | None = None,
    text: str | None = None,
) -> np.ndarray:
    """A copy of `image` with the nodes (normalised [8, 2], NaN skipped), their edges and the box."""
    out = image.copy()
    h, w = out.shape[:2]
    px = [None if not np.isfinite(p).all() else (int(round(p[0] * w)), int(round(p[1] * h))) for p in nodes]
    for a, b in FRAME_LAYOUT.edges:
        if px[a] is not None and px[b] is not None:
            cv2.line(out, px[a], px[b], _EDGE_BGR, 2, cv2.LINE_AA)
    for i, p in enumerate(px):
        if p is not None:
            cv2.circle(out, p, 5, _NODE_BGR[i], -1, cv2.LINE_AA)
            cv2.circle(out, p, 5, (0, 0, 0), 1, cv2.LINE_AA)
    if object_box is not None:
        x1, y1, x2, y2 = object_box
        cv2.rectangle(out, (int(x1 * w), int(y1 * h)), (int(x2 * w), int(y2 * h)), _BOX_BGR, 2, cv2.LINE_AA)
    if text:
        cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return out
