"""The robot's physical constants, written down once: every layer reads them from here.

    WHEELBASE_M            the car-like model's wheelbase L (yaw_rate = u_s tan(u_phi) / L): the firmware turns
                           steering into yaw rate with it, GVO plans with it, MAVLink carries yaw rate through it
    HEAD_CAMERA_*          the head RGB-D camera: image size, vertical field of view (a RealSense D435's depth
                           stream: 58 deg) and optical centre in the base frame (x forward, y left, z up); the sim
                           renders it, the edge projects detections through it
"""

from __future__ import annotations

WHEELBASE_M = 0.40
HEAD_CAMERA_SIZE_PX = (320, 240)  # width, height
HEAD_CAMERA_FOVY_DEG = 58.0
HEAD_CAMERA_MOUNT_M = (0.34, 0.0, 0.03)
