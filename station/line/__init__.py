"""How the line talks to the station besides REST: OPC UA, the PLC handshake, webhooks."""
