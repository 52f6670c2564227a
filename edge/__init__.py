"""edge: the robot-side NumPy runtime, one subpackage per stage of the data flow.

    perception/   camera frame -> detections (int8 detector) -> robot-frame positions -> person and group tracks
    grouping/     who walks with whom (online trajectory grouping, group linking)
    predict/      where everyone goes next (int8 learned predictors, classical ones, the registry by name, ADE/FDE)
    plan/         GVO: car-like kinematics, obstacles, collision check, the command
    runtime/      edge-run: pipeline, scheduler, build (the one assembly point), cli, run folder, status line
    replay/       recorded worlds (ETH/UCY, crowd replays, RGB-D recordings), NumPy only
Shared by the stages: entities (what the tracker hands on), model_file (the file format), int8_scheme (the int8
arithmetic), paths (folders and file names; no NumPy).
"""
