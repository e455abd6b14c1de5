# driver_node on the bench: two PI C-863 (X, Y) and a SmarAct MCS (Theta).
# SI units (m, m/s, rad, rad/s, s). Every parameter is validated at start; a
# nonsensical value stops the node with a message naming it.
# Daisy chain: give x_port == y_port and x_address / y_address 1..16.
# Emulators instead of hardware: `emulate_controllers` prints the pty paths.
driver_node:
  ros__parameters:
    x_port: /dev/ttyUSB0
    y_port: /dev/ttyUSB1
    theta_port: /dev/ttyUSB2
    x_baudrate: 115200
    y_baudrate: 115200
    theta_baudrate: 115200
    x_address: 0              # 0 = directly connected, 1..16 = daisy-chain address
    y_address: 0
    x_axis: "1"
    y_axis: "1"
    theta_channel: 0
    x_velocity: 1.0e-3        # [m/s] (M-111.1DG max ~1.5e-3)
    y_velocity: 1.0e-3
    theta_velocity: 0.7854    # [rad/s] 45 deg/s
    x_min: -7.5e-3            # [m] intersected with the controller's TMN?/TMX?
    x_max: 7.5e-3
    y_min: -7.5e-3
    y_max: 7.5e-3
    theta_min: -6.283185307179586   # [rad]
    theta_max: 6.283185307179586
    x_tolerance: 5.0e-7       # [m] on target when the controller says so and within this
    y_tolerance: 5.0e-7
    theta_tolerance: 1.0e-5   # [rad]
    x_reference_method: FRF   # FRF (reference switch), FNL / FPL (limit switches)
    y_reference_method: FRF
    theta_reference_direction: 0
    publish_rate: 50.0        # [Hz] /xyt/joint_states
    command_timeout: 0.3      # [s] per serial command
    default_timeout: 0.0      # [s] move timeout when the goal has none; 0 = travel time + margin
    move_timeout_margin: 2.0  # [s]
    reference_timeout: 60.0   # [s]
    reconnect_period: 0.5     # [s]
    unresponsive_after: 3     # failed replies in a row before a port counts as lost
    autostart: true           # configure + activate at start; false: wait for lifecycle transitions
