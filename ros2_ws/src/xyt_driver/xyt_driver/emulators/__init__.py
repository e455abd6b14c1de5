"""Byte-level emulators of the stage controllers on pseudo-terminals (no ROS).

`bench.ControllerBench` starts the PI C-863 pair (X, Y) and the SmarAct MCS (Θ)
with a fault-injection control socket; `emulate_controllers` is its command line.
"""
