"""PSD driver (thesis 4.4.2): Modbus TCP or RTU through pymodbus' async client;
the register map is documented in ``REGISTERS.md``."""

from drivers.psd.device import PsdDevice, PsdInfo, PsdStatus

__all__ = ["PsdDevice", "PsdInfo", "PsdStatus"]
