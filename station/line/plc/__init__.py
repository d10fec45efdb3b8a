"""PLC handshake over Modbus TCP (``modbus.py``); the register map is ``REGISTERS.md``."""

from station.line.plc.modbus import HR, Control, ErrorCode, ModbusHandshake, ResultCode, Status

__all__ = ["HR", "Control", "ErrorCode", "ModbusHandshake", "ResultCode", "Status"]
