"""Visual feedback on the top camera (Liu et al., sec. VI-A), with OpenCV.

1. The wok: pixels of the green rim band (HSV threshold), then the Hough circle transform on that mask gives
   the rim's centre and radius.
2. The content: inside the rim, pixels that are neither wok steel (dark, unsaturated) nor rim green are
   foreground candidates; the watershed algorithm, seeded with sure-foreground (eroded) and sure-background
   (the bowl's dark steel and everything outside the rim), separates the content region from the bowl.
3. The spatula blade rests on the pile and is the bowl's colour, so it hides part of the content: the
   content region is the convex hull of the watershed region (inside the rim), which fills the blade's notch.
   This halves the camera's error against the simulator's delta (benchmarks/vision_accuracy.py).
4. Relative displacement = |content centroid - wok centre| / wok radius.
5. Coverage = the content region's share of the rim's interior: the portion cue of the closed loop's
   portion target (feedback.PortionTarget), read at rest before the first push.
6. Reach toward the front and back rims = how far the content region extends from the wok centre along the
   push axis (the wok frame's +x, image up: the top camera's up vector is the world's +x), / wok radius: how
   near a spill over either rim the content comes (the simulator's `content_reach_front` / `_back`).

All of it runs on the frame bilinearly upsampled to at least `ANALYSIS_SIZE` pixels. At the cameras' 96 px the
rim radius is 24 px: the erosion, the watershed's one-pixel boundary and the rim mask cut a whole pixel off
the content's mixed-colour fringe, and beside the blade that shifts the centroid away from the spatula by
1-2 px (+0.03 in delta at rest). On the upsampled frame the fringe is split at sub-pixel precision: the
scripted benchmark's mean absolute error drops from 0.036 to 0.022 (benchmarks/vision_accuracy.py).

A frame where no rim circle is found returns `None`: the caller holds its last estimate and flags the frame
(`DisplacementTracker`), so an occluded or off-colour frame never produces a wild adjustment.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

# OpenCV HSV: H in [0, 180). The rim is saturated green; content types are off-white, orange/red/yellow,
# brown; the bowl is dark grey steel.
RIM_HUE = (40, 85)
RIM_MIN_SAT, RIM_MIN_VAL = 60, 60  # 60, not more: AV1-decoded video (the datasets) desaturates the thin rim
STEEL_MAX_SAT, STEEL_MAX_VAL = 60, 160
ANALYSIS_SIZE = 288  # px: frames are measured at >= this size (x3 for the 96 px camera; x2 gave 0.023)


@dataclass
class Measurement:
    displacement: float
    centre: tuple[float, float]   # wok centre (x, y) in pixels of the analysed (upsampled) frame
    radius: float                 # wok rim radius in those pixels
    centroid: tuple[float, float] # content centroid in those pixels
    reach_front: float            # the content's extent from the wok centre toward the front rim / rim radius
    reach_back: float             # ... toward the back rim / rim radius
    coverage: float               # the content region's share of the rim's interior
    content_mask: np.ndarray      # bool (sH, sW): the content region (visible and filled)
    visible_mask: np.ndarray      # bool (sH, sW): the part the watershed saw
    scale: int                    # s: the analysed frame is the input upsampled s times


def find_wok(rgb: np.ndarray) -> tuple[float, float, float] | None:
    """(cx, cy, r) of the green rim in pixels, or None."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    mask = cv2.inRange(hsv, (RIM_HUE[0], RIM_MIN_SAT, RIM_MIN_VAL), (RIM_HUE[1], 255, 255))
    if cv2.countNonZero(mask) < 0.01 * mask.size:
        return None
    size = min(rgb.shape[:2])
    blurred = cv2.GaussianBlur(mask, (5, 5), 1.5)
    circles = cv2.HoughCircles(blurred, cv2.HOUGH_GRADIENT, dp=1, minDist=size, param1=100, param2=12,
                               minRadius=int(0.15 * size), maxRadius=int(0.49 * size))
    if circles is None:
        return None
    # Hough's centre is quantised to a pixel (4 % of the radius at 96 px): refine it by a least-squares circle
    # fit (Kasa) to the band pixels near the Hough circle, and take the band's inner edge as the rim radius.
    cx, cy, r = circles[0, 0]
    ys, xs = np.nonzero(mask)
    near = np.abs(np.hypot(xs - cx, ys - cy) - r) < 0.3 * r
    if near.sum() < 20:
        return None
    x, y = xs[near].astype(np.float64), ys[near].astype(np.float64)
    a = np.stack([x, y, np.ones_like(x)], 1)
    sol, *_ = np.linalg.lstsq(a, x**2 + y**2, rcond=None)
    cx, cy = sol[0] / 2, sol[1] / 2
    dist = np.hypot(x - cx, y - cy)
    return float(cx), float(cy), float(np.percentile(dist, 5))


def rim_interior(shape: tuple[int, ...], cx: float, cy: float, r: float) -> np.ndarray:
    yy, xx = np.mgrid[:shape[0], :shape[1]]
    return np.hypot(xx - cx, yy - cy) < 0.97 * r


def segment_content(rgb: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Bool mask of the visible content within `inside` (the rim interior), by watershed."""
    h, w = rgb.shape[:2]
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    steel = (hsv[..., 1] < STEEL_MAX_SAT) & (hsv[..., 2] < STEEL_MAX_VAL)
    green = (hsv[..., 0] >= RIM_HUE[0]) & (hsv[..., 0] <= RIM_HUE[1]) & (hsv[..., 1] >= RIM_MIN_SAT)
    candidate = (inside & ~steel & ~green).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    sure_fg = cv2.erode(candidate, kernel, iterations=1)
    sure_bg = (~inside | (steel & ~cv2.dilate(candidate, kernel, iterations=1).astype(bool))).astype(np.uint8)
    markers = np.zeros((h, w), np.int32)
    markers[sure_bg.astype(bool)] = 1
    markers[sure_fg.astype(bool)] = 2
    markers = cv2.watershed(rgb.copy(), markers)
    return (markers == 2) & inside


def measure(rgb: np.ndarray) -> Measurement | None:
    """Relative displacement of the content in one top-camera frame (RGB uint8), or None if no wok is seen."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB frame, got shape {rgb.shape}")
    scale = analysis_scale(rgb.shape)
    rgb = upsampled(np.ascontiguousarray(rgb, dtype=np.uint8))
    wok = find_wok(rgb)
    if wok is None:
        return None
    cx, cy, r = wok
    inside = rim_interior(rgb.shape, cx, cy, r)
    visible = segment_content(rgb, inside)
    if visible.sum() < 5:
        return None
    hull = np.zeros(visible.shape, np.uint8)
    cv2.fillConvexPoly(hull, cv2.convexHull(cv2.findNonZero(visible.astype(np.uint8))), 1)
    content = visible | (hull.astype(bool) & inside)
    ys, xs = np.nonzero(content)
    centroid = (float(xs.mean()), float(ys.mean()))
    delta = min(1.0, float(np.hypot(centroid[0] - cx, centroid[1] - cy) / r))
    # a pixel's far edge, not its centre: the content reaches to the edge of its outermost pixel
    front, back = max(0.0, (cy - (ys.min() - 0.5)) / r), max(0.0, (ys.max() + 0.5 - cy) / r)
    coverage = float(content.sum() / max(inside.sum(), 1))
    return Measurement(delta, (cx, cy), r, centroid, front, back, coverage, content, visible, scale)


def analysis_scale(shape: tuple[int, ...]) -> int:
    return max(1, -(-ANALYSIS_SIZE // min(shape[:2])))


def upsampled(rgb: np.ndarray) -> np.ndarray:
    """The frame as it is analysed: bilinearly upsampled by `analysis_scale`."""
    s = analysis_scale(rgb.shape)
    return rgb if s == 1 else cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_LINEAR)


def residue_coverage(rgb: np.ndarray) -> float | None:
    """The share of the wok's rim interior that visible content covers in one top-camera frame (RGB uint8), or
    None if no wok is seen: what a serve leaves in the wok, as the camera sees it once the wok is back at rest
    (tilted over the plate, the camera sees the wok's outside). Pieces, not a pile: each covers its own disc."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) RGB frame, got shape {rgb.shape}")
    rgb = upsampled(np.ascontiguousarray(rgb, dtype=np.uint8))
    wok = find_wok(rgb)
    if wok is None:
        return None
    inside = rim_interior(rgb.shape, *wok)
    return float(segment_content(rgb, inside).sum() / max(inside.sum(), 1))


class DisplacementTracker:
    """Per-frame displacement with hold-last on undetectable frames; `reach` is the last measured frame's
    (reach_front, reach_back), `coverage` its content coverage."""

    def __init__(self):
        self.last: float | None = None
        self.reach: tuple[float, float] | None = None
        self.coverage: float | None = None
        self.flagged = 0

    def update(self, rgb: np.ndarray) -> tuple[float | None, bool]:
        m = measure(rgb)
        if m is None:
            self.flagged += 1
            return self.last, True
        self.last, self.reach, self.coverage = m.displacement, (m.reach_front, m.reach_back), m.coverage
        return m.displacement, False


def overlay(rgb: np.ndarray, m: Measurement | None) -> np.ndarray:
    """The segmentation drawn on the analysed (upsampled) frame: seen content blue, filled content light blue,
    rim circle, centre and centroid marks."""
    rgb = upsampled(np.ascontiguousarray(rgb, dtype=np.uint8))
    out = rgb.copy()
    if m is None:
        cv2.putText(out, "no wok", (4, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 0, 0), 2)
        return out
    for mask, tint in ((m.content_mask, (120, 200, 255)), (m.visible_mask, (0, 120, 255))):  # filled, then seen
        out[mask] = (0.5 * rgb[mask] + 0.5 * np.array(tint)).astype(np.uint8)
    c = tuple(int(round(v)) for v in m.centre)
    mark = 6 * m.scale
    cv2.circle(out, c, int(round(m.radius)), (255, 255, 0), m.scale)
    cv2.drawMarker(out, c, (255, 255, 0), cv2.MARKER_CROSS, mark, m.scale)
    cv2.drawMarker(out, tuple(int(round(v)) for v in m.centroid), (255, 0, 0), cv2.MARKER_TILTED_CROSS, mark, m.scale)
    return out
