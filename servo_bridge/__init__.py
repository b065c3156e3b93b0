"""servo_bridge: /joint_commands -> servo pulses over a serial link, and the MCU emulator.

Plain-Python cores (no ROS):

* :mod:`servo_bridge.calibration` - angle <-> pulse per servo, clamping reported, NaN/inf safe.
* :mod:`servo_bridge.cd4017`      - the 20 ms CD4017 frame: clock edges, reset, capacity check.
* :mod:`servo_bridge.protocol`    - host <-> MCU protocol v1 (docs/serial_protocol.md).
* :mod:`servo_bridge.link`        - pyserial transport that reconnects.
* :mod:`servo_bridge.bridge`      - heartbeat, host fail-safe, link statistics.
* :mod:`servo_bridge.emulator`    - the firmware's behaviour on a pty (hardware in the loop).

:mod:`servo_bridge.node` is the one ROS adapter. The AVR firmware is in ``firmware/``.
"""
