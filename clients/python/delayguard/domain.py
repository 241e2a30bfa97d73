"""A delayguard domain: its service names and its isolated iceoryx2 configuration.

Every process of a run (plant, guard, policies, tools) must use the same two iceoryx2
configuration keys, derived from the domain name:

- ``global.prefix`` = ``dg<tag>_`` (every shared-memory object in ``/dev/shm`` starts with it);
- ``global.root-path`` = ``/tmp/dg-iox2/<tag>/`` (service and node files, event sockets);

where ``<tag>`` is the FNV-1a 64 hash of the domain name's UTF-8 bytes, low 48 bits, as 12
lower-case hex digits (the constants are in ``ipc_layout.json``). Services live under
``delayguard/<domain>/``.
"""

import os
import re
import shutil
from typing import Optional

import iceoryx2 as iox2

from .schema import MANIFEST

_SPEC = MANIFEST["domain"]
_NAME = re.compile(r"^[A-Za-z0-9_-]+$")


class DomainError(ValueError):
    """An invalid domain or policy name."""


def tag(domain: str) -> str:
    """The 12-hex-digit tag of a domain name (FNV-1a 64, low 48 bits)."""
    h = _SPEC["fnv1a64_offset_basis"]
    for b in domain.encode("utf-8"):
        h ^= b
        h = (h * _SPEC["fnv1a64_prime"]) & 0xFFFF_FFFF_FFFF_FFFF
    return f"{h & _SPEC['tag_mask']:012x}"


def validate_policy_name(name: str) -> str:
    cap = next(c["value"] for c in MANIFEST["constants"] if c["name"] == "POLICY_NAME_CAPACITY")
    if not 1 <= len(name) <= cap or not _NAME.match(name):
        raise DomainError(f"policy name {name!r} is invalid: use 1-{cap} characters from [A-Za-z0-9_-]")
    return name


class Domain:
    """A validated domain name with its configuration and service names."""

    def __init__(self, name: str) -> None:
        if not 1 <= len(name) <= _SPEC["max_domain_len"] or not _NAME.match(name):
            raise DomainError(
                f"domain {name!r} is invalid: use 1-{_SPEC['max_domain_len']} characters "
                f"from [{_SPEC['name_chars']}]"
            )
        self.name = name
        self.tag = tag(name)

    def __repr__(self) -> str:
        return f"Domain({self.name!r})"

    @property
    def shm_prefix(self) -> str:
        """``global.prefix``: ``dg<tag>_``."""
        return _SPEC["global_prefix"].replace("<tag>", self.tag)

    @property
    def root_path(self) -> str:
        """``global.root-path``: ``/tmp/dg-iox2/<tag>/``."""
        return _SPEC["global_root_path"].replace("<tag>", self.tag)

    def iceoryx_config(self) -> "iox2.config.Config":
        """The default iceoryx2 configuration with this domain's prefix and root path."""
        config = iox2.config.default()
        config.global_cfg.prefix = iox2.FileName.new(self.shm_prefix)
        config.global_cfg.root_path = iox2.Path.new(self.root_path)
        return config

    def service(self, name: str) -> str:
        """The full service name of ``name`` (e.g. ``plant/state``, ``policy/pp``)."""
        return _SPEC["service_root"].replace("<domain>", self.name) + name

    def policy_service(self, policy: str) -> str:
        return self.service("policy/" + validate_policy_name(policy))

    def node(self, name: str = "py") -> "iox2.Node":
        """An iceoryx2 node in this domain (signal handling left to the caller)."""
        return (
            iox2.NodeBuilder.new()
            .name(iox2.NodeName.new(name))
            .config(self.iceoryx_config())
            .signal_handling_mode(iox2.SignalHandlingMode.Disabled)
            .create(iox2.ServiceType.Ipc)
        )

    def remove_resources(self) -> int:
        """Removes every shared-memory object and iceoryx2 file of the domain.

        Call it when a run is over and no process of the domain is left: ports and services
        go away with their last user, but iceoryx2 keeps a small per-configuration segment
        (``/dev/shm/dg<tag>_..global_mgmt`` or similar) and empty folders under the root path on
        purpose. Returns how many objects were removed. :func:`remove_if_unused` checks first.
        """
        removed = 0
        prefix = self.shm_prefix
        try:
            entries = os.listdir("/dev/shm")
        except FileNotFoundError:
            entries = []
        for entry in entries:
            if entry.startswith(prefix):
                try:
                    os.remove(os.path.join("/dev/shm", entry))
                    removed += 1
                except FileNotFoundError:
                    pass
        if os.path.isdir(self.root_path):
            shutil.rmtree(self.root_path, ignore_errors=True)
            removed += 1
        return removed

    def remove_if_unused(self, config: Optional["iox2.config.Config"] = None) -> bool:
        """Removes the domain's files if no live node uses it (dead nodes are cleaned first)."""
        config = config or self.iceoryx_config()
        try:
            states = iox2.Node.list(iox2.ServiceType.Ipc, config)
        except Exception:  # noqa: BLE001 - cannot tell: leave the files
            return False
        for state in states:
            if isinstance(state, iox2.NodeState.Dead):
                try:
                    state._0.try_remove_stale_resources()
                except Exception:  # noqa: BLE001 - best effort, like the Rust side
                    pass
            else:
                return False
        self.remove_resources()
        return True
