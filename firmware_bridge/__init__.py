"""firmware_bridge: the wire between the companion board and the robot's firmware.

protocol/ (the only modules that pack or unpack bytes)
    spec               CAN frame ids, bit layouts, scales, ranges, units, fingerprint (the one source)
    messages           what travels between host and firmware, independent of the wire
    can_codec          encode / decode CAN frames
    dbc                writes sgnav.dbc from spec
    mavlink_codec      MAVLink 2 (standard common messages) encode / decode
    lowlevel_structs   Unitree-style LowCmd / LowState structs
    crc                STM32/Unitree CRC-32 (table and vectorised) and CRC-16
    sequence           sequence counters
host/ (the companion board's side)
    streaming          HostTransport interface and the shared stream machinery
    can_host           CanHost over any python-can bus (can_bus: bus specs)
    mavlink_host       MavlinkHost over serial / pty / UDP (byte_port: ports)
    process_host       ProcessHost: the command stream in a process of its own
    transport          open_host_transport(can=... | mavlink=...)
    can_log            CanLog: python-can writers by suffix (candump .log default), flush, rotation, clock
    stream_check       a firmware stand-in that stamps every command it receives
firmware/ (the robot's side)
    node               FirmwareNode: validation, car-like -> velocity, limits, failsafe
    link               FirmwareCanLink / FirmwareMavlinkLink: wire <-> node (drain, newest command only)
    command_age        how old a received command is: CAN receive stamps, MAVLink time_boot_ms
    lowlevel           LowLevel (sim or robot implements it), damped stand
    runtime            FirmwareRuntime: one low-level period, link -> node -> gait -> LowLevel
gait/
    base               the Gait seam and StandGait
    trot               TrotGait (kinematics: leg FK/IK, balance: stance forces, estimate: base velocity)
shared: robot (physical constants), carlike (car-like command -> velocity), clock, config, errors.
Bench: `sgnav bench bridge` (bench.main).
"""
