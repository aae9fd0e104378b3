"""Network addresses the bench's servers bind to (the HiL servers, ``bench web``)."""

from __future__ import annotations

import ipaddress
import re

__all__ = ["LOOPBACK_NAMES", "host_port_problem", "is_loopback"]

#: a host name: dot-separated labels of letters, digits and inner hyphens (RFC 1123)
_HOST_NAME = re.compile(r"^(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*\.?$")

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


def host_port_problem(text: str) -> str | None:
    """What is wrong with ``text`` as ``HOST:PORT`` (a host name or an IPv4 address, or an
    IPv6 address in brackets, ``[::1]:31763``; a port 1 … 65535), or None. Resolves
    nothing."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        return f"{text!r} is not HOST:PORT (e.g. localhost:31763 or [::1]:31763)"
    if not port.isascii() or not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"{text!r}: the port must be a number 1 … 65535, got {port!r}"
    if host.startswith("[") and host.endswith("]"):
        try:
            ipaddress.IPv6Address(host[1:-1])
        except ValueError:
            return f"{text!r}: {host} is not an IPv6 address"
        return None
    if ":" in host:
        return f"{text!r}: an IPv6 address goes in brackets, [{host}]:{port}"
    if len(host) > 253 or not _HOST_NAME.match(host):
        return f"{text!r}: {host!r} is not a host name or address"
    return None
