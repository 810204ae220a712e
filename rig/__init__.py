"""The cantilever bend-test rig: transports, drivers, devices, the bend-test procedure, the simulator."""
