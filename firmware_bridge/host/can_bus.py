"""Open a python-can bus from a one-string spec (what `--can` takes).

    virtual:ch0                     python-can's in-process virtual bus
    socketcan:can0                  Linux SocketCAN
    slcan:/dev/ttyACM0@1000000      serial-line CAN adapter (serial baud after @)
    udp_multicast:239.0.0.1         python-can's UDP multicast bus (group address)
    config  or  config:CONTEXT      python-can's own config file / CAN_* environment
Any other `INTERFACE:CHANNEL` whose interface python-can knows also works;
keyword arguments (bitrate, receive_own_messages, ...) pass through.
"""

from __future__ import annotations

from typing import Any

import can

from firmware_bridge.errors import ConfigError, TransportError


def parse_bus_spec(spec: str) -> dict[str, Any]:
    """Spec string -> keyword arguments for `can.Bus`."""
    if not isinstance(spec, str) or not spec.strip():
        raise ConfigError("a CAN bus spec is INTERFACE:CHANNEL (e.g. virtual:ch0) or config[:CONTEXT]")
    spec = spec.strip()
    head, sep, rest = spec.partition(":")
    if head == "config":
        return {"context": rest} if rest else {}
    if not sep or not rest:
        raise ConfigError(
            f"CAN bus spec {spec!r} must be INTERFACE:CHANNEL, e.g. virtual:ch0 or socketcan:can0"
        )
    if head not in can.VALID_INTERFACES:
        raise ConfigError(
            f"unknown python-can interface {head!r}; valid: {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    return {"interface": head, "channel": rest}


def open_bus(spec: str, **kwargs: Any) -> can.BusABC:
    """Open the bus named by `spec`; failures to open become TransportError naming the spec."""
    args = parse_bus_spec(spec) | kwargs
    try:
        return can.Bus(**args)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise TransportError(f"cannot open CAN bus {spec!r}: {exc}") from exc


def send_logged(bus: can.BusABC, msg: can.Message, log: Any = None, timeout_s: float = 0.1) -> None:
    """Send one frame, then hand it to the log (a python-can Listener) so the log holds what was sent.

    `timeout_s`: how long a full TX queue may hold the caller; 0 never waits (the firmware: a frame the
    queue refuses raises TransportError at once and is not logged, since it was not sent)."""
    try:
        bus.send(msg, timeout=timeout_s)
    except can.CanError as exc:
        raise TransportError(f"CAN send failed: {exc}") from exc
    if log is not None:
        log.on_message_received(msg)
