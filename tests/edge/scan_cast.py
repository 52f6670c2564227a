"""Scans cast by hand for the tests: upright cylinders and walls around a sensor at the origin."""

import math

import numpy as np

from edge.perception.scan import LaserScan, full_turn

MOUNT_H = 0.37
ELEV = np.radians([2.0, 6.0, 11.0, 17.0])
BEAMS = 540


def cast(cylinders=(), walls=(), beams=BEAMS, elev=ELEV, stamp_s: float = 0.0) -> LaserScan:
    """cylinders: (x, y, radius, height); walls: ((x0, y0), (x1, y1), height). Sensor at the origin, MOUNT_H up."""
    a0, da = full_turn(beams)
    az = a0 + da * np.arange(beams)
    dx, dy = np.cos(az), np.sin(az)
    ranges = np.full((len(elev), beams), np.inf, dtype=np.float64)
    for k, e in enumerate(elev):
        best = np.full(beams, np.inf)  # flat distance
        for cx, cy, rad, height in cylinders:
            b = dx * cx + dy * cy
            disc = b * b - (cx * cx + cy * cy - rad * rad)
            t = np.where(disc >= 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
            t = np.where((t > 0) & (MOUNT_H + t * math.tan(e) <= height), t, np.inf)
            best = np.minimum(best, t)
        for (x0, y0), (x1, y1), height in walls:
            ex, ey = x1 - x0, y1 - y0
            den = dx * ey - dy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (x0 * ey - y0 * ex) / den
                s = (x0 * dy - y0 * dx) / den
            ok = (t > 0) & (s >= 0) & (s <= 1) & (MOUNT_H + t * math.tan(e) <= height)
            best = np.minimum(best, np.where(ok, t, np.inf))
        ranges[k] = best / math.cos(e)
    return LaserScan(stamp_s, a0, da, 0.05, 30.0, np.asarray(elev, dtype=np.float64), ranges.astype(np.float32),
                     mount_m=(0.0, 0.0, MOUNT_H))
