"""The simulated rig: one physics model behind real servers (Modbus TCP/RTU, serial ASCII on a pty)."""
