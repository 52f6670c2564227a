"""firmware_bridge: the wire between the companion board and the robot's firmware.

Protocol (the only modules that pack or unpack bytes)
    protocol_spec      CAN frame ids, bit layouts, scales, ranges, units, fingerprint (the one source)
    protocol_can       encode / decode CAN frames
    protocol_dbc       writes sgnav.dbc from protocol_spec
    protocol_mavlink   MAVLink 2 (standard common messages) encode / decode
    protocol_lowlevel  Unitree-style LowCmd / LowState structs
    protocol_crc       STM32/Unitree CRC-32 (table and vectorised) and CRC-16
Host side
    host               HostTransport interface and the shared stream machinery
    host_can           CanHost over any python-can bus (can_bus: bus specs)
    host_mavlink       MavlinkHost over serial / pty / UDP (byte_port: ports)
    transport          open_host_transport(can=... | mavlink=...)
    can_log            CanLog: python-can writers by suffix (candump .log default), flush, rotation, clock
Robot side
    firmware_node      FirmwareNode: validation, car-like -> velocity, limits, failsafe
    firmware_link      FirmwareCanLink / FirmwareMavlinkLink: wire <-> node (drain, newest command only)
    command_age        how old a received command is: CAN receive stamps, MAVLink time_boot_ms
    lowlevel, gait     LowLevel (sim or robot implements it), damped stand, Gait seam
    firmware_runtime   FirmwareRuntime: one low-level period, link -> node -> gait -> LowLevel
Bench: `sgnav bench bridge` (bench.main).
"""
