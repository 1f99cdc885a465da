"""omnizen.drivers: the real robot behind the simulator's topics.

protocol.py (+ protocol_spec.toml)  frames, COBS, CRC-16, the codec built from the one spec
codegen.py                          firmware headers generated from the spec and robot.toml
driver_core.py                      link state machine, readings, setpoints, deadman (no I/O)
serial_driver.py                    pyserial port + reconnect with backoff around the core
driver_node.py                      DriverNode: cmd/wheels in, sensors/* out
emulator.py                         the firmware's behaviour behind a pty, for tests
cli.py                              `omnizen driver probe | emulate | codegen`
firmware/                           the Arduino Mega sketch, Makefile, install_deps.sh
simavr/                             firmware-in-the-loop harness (simavr, UART0 on a pty)
"""
