"""The pendulum rig: serial protocol, driver and emulator."""
