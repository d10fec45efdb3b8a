"""Laser deflection scanner driver (thesis 4.4.1): binary framed protocol over
serial (pyserial) or USB bulk (pyusb); see ``PROTOCOL.md`` for the wire format."""

from drivers.scanner.device import ScanConfig, ScannerDevice, ScannerInfo, ScanStats

__all__ = ["ScanConfig", "ScanStats", "ScannerDevice", "ScannerInfo"]
