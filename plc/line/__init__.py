"""Line PLC interface: PackML state machine, Modbus register map and the Modbus TCP server."""
