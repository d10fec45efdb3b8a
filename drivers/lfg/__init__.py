"""Light-field generator (thesis chapter 3): a display under a microlens array,
driven over TCP by ``LfgClient``. ``codec`` is the sans-IO wire format
(``PROTOCOL.md``), ``patterns`` the one definition of the coded stripe patterns,
``transport`` the TCP pipe, ``device`` the async client."""

from .device import LfgClient, LfgInfo
from .patterns import n_bits, stripe_pattern

__all__ = ["LfgClient", "LfgInfo", "n_bits", "stripe_pattern"]
