"""The robot's side of the wire: the firmware node, its links, the low-level interface and the runtime loop."""
