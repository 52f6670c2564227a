"""Choose the host transport from what `edge-run` was given (`--can SPEC` or `--mavlink DEVICE`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from firmware_bridge.errors import ConfigError
from firmware_bridge.host.can_host import CanHost, CanHostConfig
from firmware_bridge.host.mavlink_host import MavlinkHost, MavlinkHostConfig
from firmware_bridge.host.streaming import HostTransport


def open_host_transport(
    can: str | None = None, mavlink: str | None = None, config: Mapping[str, Any] | None = None
) -> HostTransport:
    """Exactly one of `can` (bus spec) or `mavlink` (device spec); `config`: the other config keys."""
    if (can is None) == (mavlink is None):
        raise ConfigError("give exactly one of --can INTERFACE:CHANNEL or --mavlink DEVICE")
    extra = dict(config or {})
    if can is not None:
        return CanHost(config=CanHostConfig.from_dict({**extra, "bus": can}))
    return MavlinkHost(config=MavlinkHostConfig.from_dict({**extra, "device": mavlink}))
