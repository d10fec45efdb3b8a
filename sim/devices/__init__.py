"""Device simulators: each serves one device on 127.0.0.1 (port 0), a pty or a
pyusb backend, over the same wire protocol as its driver, with seeded noise and
a ``faults`` hook. Submodules are imported on use (``sim.devices.scanner``,
``sim.devices.psd``, ...) so that importing one does not pull in the others."""
