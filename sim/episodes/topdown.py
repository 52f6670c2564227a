"""Top-down PNG of one closed-loop episode (OpenCV, no display): robot path, people, groups, predictions.

Drawn in the scene frame, 1 m grid: people's tracks during the episode (group
members in their group's colour, people alone grey), their final positions as
body disks, the robot's path (black, thick) with start (green) and goal (red),
and at about 1 Hz the controller's predicted obstacle paths (thin, orange) and
its chosen path (blue), blended light. Clutter (static boxes) is drawn dark grey.
Collisions, with people or clutter, are marked with a red ring.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from edge.entities import PERSON_RADIUS_M

PX_PER_M = 40
MARGIN_M = 2.0


@dataclass
class Trace:
    robot_xy: list[np.ndarray] = field(default_factory=list)  # per control step (2,)
    people_xy: list[np.ndarray] = field(default_factory=list)  # per control step (n, 2), NaN absent
    predictions: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # (M, S+1, 2), (S+1, 2)
    collisions_xy: list[np.ndarray] = field(default_factory=list)
    boxes_xy: list[np.ndarray] = field(default_factory=list)  # clutter footprints, (4, 2) corners each


def draw_topdown(
    path: Path,
    trace: Trace,
    start_m: tuple[float, float],
    goal_m: tuple[float, float],
    people_rgb: np.ndarray,
    title: str,
    view_radius_m: float = 9.0,
) -> None:
    """people_rgb: (n, 3) floats 0..1, one colour per person (group colour or grey)."""
    robot = np.array(trace.robot_xy) if trace.robot_xy else np.array([start_m])  # (T, 2)
    pts = np.vstack([robot, [start_m], [goal_m]])
    lo = pts.min(axis=0) - MARGIN_M
    hi = pts.max(axis=0) + MARGIN_M
    centre = 0.5 * (lo + hi)
    half = np.maximum(0.5 * (hi - lo), view_radius_m * 0.6)
    lo, hi = centre - half, centre + half
    size = np.ceil((hi - lo) * PX_PER_M).astype(int)
    img = np.full((size[1], size[0], 3), 255, dtype=np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:  # (k, 2) metres -> (k, 2) int pixels, y up
        xy = np.atleast_2d(xy)
        u = (xy[:, 0] - lo[0]) * PX_PER_M
        v = (hi[1] - xy[:, 1]) * PX_PER_M
        return np.stack([u, v], axis=1).round().astype(np.int32)

    for gx in np.arange(np.ceil(lo[0]), hi[0]):
        u = int((gx - lo[0]) * PX_PER_M)
        cv2.line(img, (u, 0), (u, size[1] - 1), (235, 235, 235), 1)
    for gy in np.arange(np.ceil(lo[1]), hi[1]):
        v = int((hi[1] - gy) * PX_PER_M)
        cv2.line(img, (0, v), (size[0] - 1, v), (235, 235, 235), 1)
    bgr = (people_rgb[:, ::-1] * 255).astype(int)  # (n, 3)
    for corners in trace.boxes_xy:
        cv2.fillPoly(img, [px(corners)], (90, 90, 90), cv2.LINE_AA)
    if trace.people_xy:
        people = np.stack(trace.people_xy)  # (T, n, 2)
        for j in range(people.shape[1]):
            track = people[:, j]
            ok = ~np.isnan(track[:, 0])
            if ok.sum() >= 2:
                colour = tuple(int(c) for c in bgr[j])
                cv2.polylines(img, [px(track[ok])], False, colour, 1, cv2.LINE_AA)
        last = people[-1]
        for j in np.flatnonzero(~np.isnan(last[:, 0])).tolist():
            colour = tuple(int(c) for c in bgr[j])
            cv2.circle(img, tuple(px(last[j])[0]), int(PERSON_RADIUS_M * PX_PER_M), colour, -1, cv2.LINE_AA)
    if trace.predictions:
        overlay = img.copy()
        for centres, chosen in trace.predictions:
            for row in centres:
                cv2.polylines(overlay, [px(row)], False, (60, 150, 255), 1, cv2.LINE_AA)
            cv2.polylines(overlay, [px(chosen)], False, (220, 120, 30), 2, cv2.LINE_AA)
        img = cv2.addWeighted(overlay, 0.35, img, 0.65, 0.0)
    if robot.shape[0] >= 2:
        cv2.polylines(img, [px(robot)], False, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.circle(img, tuple(px(np.array(start_m))[0]), 7, (40, 170, 40), -1, cv2.LINE_AA)
    cv2.circle(img, tuple(px(np.array(goal_m))[0]), 7, (40, 40, 220), -1, cv2.LINE_AA)
    for xy in trace.collisions_xy:
        cv2.circle(img, tuple(px(xy)[0]), 14, (0, 0, 255), 2, cv2.LINE_AA)
    cv2.putText(img, title, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (20, 20, 20), 1, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
