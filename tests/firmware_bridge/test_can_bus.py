"""Bus specs and MAVLink port specs."""

import importlib.util
import os
import socket

import can
import pytest

from firmware_bridge.errors import ConfigError, TransportError
from firmware_bridge.host.byte_port import open_port, open_pty_pair
from firmware_bridge.host.can_bus import open_bus, parse_bus_spec
from firmware_bridge.host.can_host import CanHostConfig


def test_parse_bus_specs():
    assert parse_bus_spec("virtual:ch0") == {"interface": "virtual", "channel": "ch0"}
    assert parse_bus_spec("socketcan:can0") == {"interface": "socketcan", "channel": "can0"}
    assert parse_bus_spec("slcan:/dev/ttyACM0@1000000") == {
        "interface": "slcan",
        "channel": "/dev/ttyACM0@1000000",
    }
    assert parse_bus_spec("udp_multicast:239.0.0.1") == {"interface": "udp_multicast", "channel": "239.0.0.1"}
    assert parse_bus_spec("config") == {}
    assert parse_bus_spec("config:robot") == {"context": "robot"}
    with pytest.raises(ConfigError, match="valid:.*virtual"):
        parse_bus_spec("vcan:can0")
    with pytest.raises(ConfigError, match="INTERFACE:CHANNEL"):
        parse_bus_spec("virtual")
    with pytest.raises(ConfigError):
        CanHostConfig(bus="nope:0")
    with pytest.raises(ConfigError, match="unknown key"):
        CanHostConfig.from_dict({"bus": "virtual:x", "baud": 5})


def test_open_virtual_bus():
    bus = open_bus(f"virtual:spec-{os.getpid()}")
    try:
        assert isinstance(bus, can.BusABC)
    finally:
        bus.shutdown()


def _af_can_available() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
        return True
    except (AttributeError, OSError):
        return False


@pytest.mark.skipif(_af_can_available(), reason="SocketCAN exists here: the failure path is not reachable")
def test_socketcan_unavailable_is_a_transport_error():
    with pytest.raises(TransportError, match="socketcan:vcan0"):
        open_bus("socketcan:vcan0")


@pytest.mark.skipif(
    importlib.util.find_spec("msgpack") is not None,
    reason="msgpack installed: opening udp_multicast would join a group on the real network",
)
def test_udp_multicast_without_msgpack_is_a_transport_error():
    with pytest.raises(TransportError, match="msgpack"):
        open_bus("udp_multicast:239.0.0.1")


def test_port_specs():
    with pytest.raises(ConfigError):
        open_port("udpout:127.0.0.1")
    with pytest.raises(ConfigError):
        open_port("/dev/null@fast")
    with pytest.raises(ConfigError, match="baud"):
        open_port("/dev/null@12345")
    with pytest.raises(TransportError, match="not a serial device"):
        open_port("/dev/null")
    with open_pty_pair() as pty:
        port = open_port(f"{pty.slave_path}@115200")
        port.write(b"\x00\x0d\x0a\xfd")  # raw: no CR/LF translation, no echo
        assert pty.master.read(1.0) == b"\x00\x0d\x0a\xfd"
        assert port.read(0.0) == b""
        port.close()


def test_open_host_transport_picks_one_wire():
    from firmware_bridge.host.can_host import CanHost
    from firmware_bridge.host.mavlink_host import MavlinkHost
    from firmware_bridge.host.transport import open_host_transport

    with pytest.raises(ConfigError):
        open_host_transport()
    with pytest.raises(ConfigError):
        open_host_transport(can="virtual:a", mavlink="udpout:127.0.0.1:1")
    with pytest.raises(ConfigError, match="unknown key"):
        open_host_transport(can="virtual:a", config={"rate": 5})
    host = open_host_transport(can=f"virtual:pick-{os.getpid()}", config={"rate_hz": 100, "stream": False})
    assert isinstance(host, CanHost) and host.config.rate_hz == 100.0
    host.close()
    with open_pty_pair() as pty:
        host = open_host_transport(mavlink=pty.slave_path, config={"stream": False})
        assert isinstance(host, MavlinkHost)
        host.close()
