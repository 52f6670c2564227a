"""The companion board's side of the wire: host transports, buses, ports, CAN logs."""
