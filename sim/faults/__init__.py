"""Seeded, composable fault injection for the lockstep episode (sim.episodes.episode) and the wire tests.

    spec       the SPEC grammar (parse_fault_spec, FaultSpec, FAULT_CLASSES): see its docstring
    plan       FaultPlan: one episode's faults, its seeded random streams and what happened
    wire       FaultyBus: CAN faults host -> firmware
    serial     FaultyPort: MAVLink byte faults
    perception PerceptionFaults: camera frames and the detector's people
    lidar      LidarFaults: LiDAR sweeps dropped, frozen, with phantoms, a blinded sector
    clock      JumpClock (the firmware's clock jumps) and StopMonitor (failsafe stops, drive gaps)
"""
