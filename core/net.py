"""Network addresses the bench's servers bind to (the HiL servers, ``bench web``)."""

from __future__ import annotations

import ipaddress

__all__ = ["LOOPBACK_NAMES", "is_loopback"]

#: host names that are this machine's loopback without asking a resolver
LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain"})


def is_loopback(host: str) -> bool:
    """Whether binding ``host`` keeps a server on this machine: an address in
    127.0.0.0/8, ``::1`` (also as ``[::1]``, or IPv4-mapped ``::ffff:127.0.0.1``), or a
    loopback name (any case). Resolves nothing (no DNS): any other name, and the
    wildcards ``0.0.0.0`` and ``::``, are not loopback."""
    name = host.strip().strip("[]").lower()
    if name in LOOPBACK_NAMES:
        return True
    try:
        address = ipaddress.ip_address(name)
    except ValueError:
        return False
    if isinstance(address, ipaddress.IPv6Address) and address.ipv4_mapped is not None:
        address = address.ipv4_mapped
    return address.is_loopback
