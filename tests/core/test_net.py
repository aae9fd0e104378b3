"""The one loopback check every server uses (core.net.is_loopback): no resolver asked."""

from __future__ import annotations

import pytest

from core.net import is_loopback

LOOPBACK = (
    "127.0.0.1",
    "127.0.0.2",
    "127.255.255.254",
    "::1",
    "[::1]",
    "localhost",
    "LOCALHOST",
    "localhost.localdomain",
    "::ffff:127.0.0.1",
)
NOT_LOOPBACK = ("0.0.0.0", "::", "192.168.1.10", "10.0.0.1", "::ffff:10.0.0.1", "example.com", "")


@pytest.mark.parametrize("host", LOOPBACK)
def test_loopback_addresses_and_names(host):
    assert is_loopback(host)


@pytest.mark.parametrize("host", NOT_LOOPBACK)
def test_wildcards_other_addresses_and_names_are_not(host):
    assert not is_loopback(host)


def test_no_name_is_resolved(monkeypatch):
    import socket

    def refuse(*args, **kwargs):
        raise AssertionError("is_loopback asked the resolver")

    monkeypatch.setattr(socket, "getaddrinfo", refuse)
    monkeypatch.setattr(socket, "gethostbyname", refuse)
    assert is_loopback("localhost") and not is_loopback("bench-pc.example")
