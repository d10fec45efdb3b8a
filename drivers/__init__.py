"""Device drivers: one package per device kind, each a pure codec, a transport and
async device logic behind a small protocol (``connect``, ``close``, ``stop``)."""
