"""Where a webhook registered through the API may point (``POST /api/v1/webhooks/endpoints``).

An admin can register an endpoint at run time, so its URL is checked first: ``http`` or
``https``, a host that resolves, and — unless ``webhook_local_targets`` is set — no
address on this machine or its link (loopback ``127.0.0.0/8`` and ``::1``, link-local
``169.254.0.0/16`` with the cloud metadata address, ``fe80::/10``, the unspecified and
multicast addresses): a station token must not turn the station into a client of its own
services. Private line networks (10/8, 172.16/12, 192.168/16) are what an MES uses, so
they are allowed.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Callable
from urllib.parse import urlsplit

__all__ = ["check_target"]

Resolver = Callable[[str, int], list[str]]


def _resolve(host: str, port: int) -> list[str]:
    return sorted({str(ai[4][0]) for ai in socket.getaddrinfo(host, port,
                                                                type=socket.SOCK_STREAM)})


def _local(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> bool:
    if isinstance(ip, ipaddress.IPv6Address) and ip.ipv4_mapped is not None:
        ip = ip.ipv4_mapped
    return ip.is_loopback or ip.is_link_local or ip.is_unspecified or ip.is_multicast


def check_target(url: str, *, allow_local: bool, resolve: Resolver | None = None
                 ) -> list[str]:
    """The addresses ``url`` resolves to (``resolve``: host, port → addresses; default the
    system resolver); ``ValueError`` (the reason) when it may not be a webhook target."""
    resolve = resolve or _resolve
    parts = urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise ValueError(f"webhook URL must be http(s)://host/...; got {url!r}")
    host = parts.hostname
    try:
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError as exc:
        raise ValueError(f"webhook URL has a bad port: {exc}") from None
    try:
        addresses = [str(ipaddress.ip_address(host))]
    except ValueError:
        if host == "localhost" or host.endswith(".localhost"):
            addresses = ["127.0.0.1"]
        else:
            try:
                addresses = resolve(host, port)
            except OSError as exc:
                raise ValueError(f"webhook host {host!r} does not resolve ({exc})") from None
    if not addresses:
        raise ValueError(f"webhook host {host!r} does not resolve")
    local = [a for a in addresses if _local(ipaddress.ip_address(a.split("%")[0]))]
    if local and not allow_local:
        raise ValueError(f"webhook host {host!r} is {', '.join(local)}: loopback, link-local "
                         "and multicast targets are refused (set webhook_local_targets: true "
                         "in station.yaml for a receiver on this PC)")
    return addresses


