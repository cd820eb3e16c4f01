# Parameters of the uwr nodes (ROS 2 Jazzy): `--ros-args --params-file config/uwr.yaml`. The keys
# /**/<node> apply in any namespace (`-r __ns:=/robot1`). Every value is the node's declared
# default, in SI units (REP 103); test_config_file_mirrors_every_declared_default checks it.
/**/uwr_sim_node:
  ros__parameters:
    mode: lockstep            # lockstep (owns /clock, waits for each command) | realtime
    control_period: 0.01      # s, one plant step per command (lockstep) or timer period
    duration: 0.0             # s of simulated time to run; 0 runs for ever
    exit_when_done: true      # with a duration: exit 0 once done (ros2 launch then ends the run)
    scenario: paper           # nominal | paper (eq. 29) | constant (the four values below)
    thruster_model: velocity  # velocity (eq. 3) | torque (eq. 2)
    thruster_tau: 0.05        # s, T_v of eq. (3a); 0 is an ideal servo
    thruster_alpha: 0.1       # 1/rad, alpha of eq. (2a)
    substeps: 10              # RK4 steps per control period
    initial_x: 0.0            # m
    initial_xdot: 0.0         # m/s
    initial_omega: 0.0        # rad/s
    mass_kg: 70.0             # kg (scenario constant)
    drag_coefficient: 14.0    # N*s^2/m^2 (scenario constant)
    thrust_forward: 0.00167   # N/(rad/s)^2 (scenario constant)
    thrust_backward: 0.00293  # N/(rad/s)^2 (scenario constant)
    noise_std_x: 0.0          # m, measurement noise on the published position
    noise_std_xdot: 0.0       # m/s, measurement noise on the published velocity
    noise_std_omega: 0.0      # rad/s, measurement noise on the published motor speed (encoder)
    noise_seed: 0             # seed of the measurement noise
    min_state_subscribers: 1  # lockstep: matched /uwr/state subscribers needed to start
    min_clock_subscribers: 0  # lockstep: matched /clock subscribers needed to start
    start_gate: ''            # lockstep: also wait for this node's /uwr/state subscription (uwr_closed_loop's); '' none
    step_timeout: 1.0         # s of wall time before an unanswered step is published again
    realtime_priority: 0      # SCHED_FIFO priority 1-99 of every thread; 0: normal scheduling
    command_source: uwr_controller_node  # the one node whose commands are taken (others: all refused)
    command_timeout: 0.25     # s: realtime, no command for this long gives thrust command 0
    time_origin: -1.0         # realtime: ROS time [s] where eq. (29)'s time is 0; < 0: first tick; settable while to come

/**/uwr_trajectory_node:
  ros__parameters:
    amplitude: 0.25           # m, A of x_d = A (1 - cos(2 pi t / T))
    period: 10.0              # s, T
    start_time: 0.0           # s of path time; at rest at 0 before
    periods: 0                # periods to run, then at rest; 0 runs for ever (excitation: sweeps)
    path: cosine              # cosine (the paper) | excitation (identification runs)
    fastest_period: 4.0       # s, excitation: period of the last, fastest cycle
    sweep_cycles: 3           # excitation: cycles per sweep, periods period..fastest_period
    rate_hz: 100.0            # Hz, publishing rate without sim time (one per /clock step with)
    preview_points: 10        # points per message, the first at its stamp
    preview_step: 0.01        # s between points
    time_origin: -1.0         # s of ROS time where path time is 0; < 0: the node's start; settable while to come

/**/uwr_controller_node:
  ros__parameters:
    controller: rnpc          # rnpc | npc | smc | pi | nmpc | rnpc_ct
    h: 1.0                    # s, prediction interval (npc, rnpc)
    lam: 0.0                  # control weight of J, eq. (8) (npc, rnpc)
    s_lim: 0.0001             # boundary layer of s = e^T P b (rnpc)
    bound: paper              # paper (1 - 1/beta) | rigorous (beta - 1) (rnpc)
    q11: 1.0                  # Lyapunov weight Q (rnpc)
    q12: 0.0
    q22: 1.0
    mass_max: 120.0           # kg, M_max (rnpc, smc)
    mass_min: 50.0            # kg, M_min
    drag_max: 40.0            # N*s^2/m^2, C_D,max
    beta: 0.0                 # gain-ratio bound; 0 derives sqrt(M_max/M_min)
    drift_gain: -1.0          # 1/m, F/xdot^2; < 0 derives it from the ranges
    smc_lambda: 2.0           # 1/s, sliding surface slope (smc)
    eta: 0.1                  # m/s^2, reaching margin (smc)
    phi: 0.05                 # m/s, boundary layer (smc)
    position_gain: 1.4142     # 1/s, k_x (pi)
    velocity_gain: 83832.0    # rad^2/s^2 per m/s, k_p (pi)
    integral_gain: 83832.0    # rad^2/s^2 per m, k_i (pi)
    thrust_forward_min: 0.00117   # N/(rad/s)^2, C_T forward range (rnpc_ct; eq. 29)
    thrust_forward_max: 0.00217
    thrust_backward_min: 0.00243  # N/(rad/s)^2, C_T backward range (rnpc_ct)
    thrust_backward_max: 0.00343
    nmpc_horizon: 1.0         # s, prediction horizon (nmpc)
    nmpc_steps: 20            # shooting intervals over the horizon
    nmpc_weight_x: 1000000.0  # 1/m^2, position error weight
    nmpc_weight_v: 1000.0     # s^2/m^2, velocity error weight
    nmpc_weight_a: 1.0        # s^4/m^2, thrust acceleration weight
    nmpc_max_iterations: 50   # IPOPT iterations per solve
    nmpc_max_solve_time: 0.1  # s, wall-time budget of one solve; one that runs out commands 0
    model_mass_kg: 70.0       # kg, M_hat
    model_drag_coefficient: 14.0   # N*s^2/m^2, C_D_hat
    model_thrust_forward: 0.00167  # N/(rad/s)^2, C_T_hat forward
    model_thrust_backward: 0.00293 # N/(rad/s)^2, C_T_hat backward
    input_limit: 44100.0      # rad^2/s^2, |Omega|Omega|| limit
    state_timeout: 0.1        # s: a state older, or none for this long, gives command 0
    watchdog_period: 0.01     # s between watchdog checks
    rejoin_time: 5.0          # s, after a re-arm: the blend from where the robot is back into the path
    realtime_priority: 0      # SCHED_FIFO priority 1-99 of every thread; 0: normal scheduling

/**/uwr_recorder:
  ros__parameters:
    output: ''                # bag directory to create; '' gives uwr_bag_<UTC date-time>
    topics:                   # recorded topics (the uwr contract)
      - /uwr/state
      - /uwr/thruster/state
      - /uwr/thruster/thrust
      - /uwr/reference
      - /uwr/thruster/command
      - /uwr/controller/status
      - /diagnostics
      - /clock
      - /uwr/estop            # the operator's e-stop (std_msgs/Bool), when one is published
    all_topics: false         # also record every other topic found in the graph
    compression: zstd         # chunk compression: zstd | lz4 | none
    chunk_size: 1048576       # bytes: close a chunk at this size
    chunk_duration: 1.0       # s: close a chunk this often (what a crash can lose)
    split_size: 0             # bytes: start a new .mcap file at this size; 0: never
    split_duration: 0.0       # s of recorded time per .mcap file; 0: never
    fsync: true               # fsync each closed chunk
    queue_depth: 1000         # messages of subscription history per topic
    discovery_period: 0.5     # s between graph polls (new publishers, new topics)

/**/uwr_foxglove:
  ros__parameters:
    address: 127.0.0.1        # IP address to listen on; 0.0.0.0 every interface (no authentication: only when asked)
    port: 8765                # TCP port; 0: any free one (logged)
    topics:                   # contract topics served (every one)
      - /uwr/state
      - /uwr/thruster/state
      - /uwr/thruster/thrust
      - /uwr/reference
      - /uwr/thruster/command
      - /uwr/controller/status
      - /diagnostics
      - /clock
      - /uwr/estop
    controller_node: uwr_controller_node  # whose parameters the parameter panel shows and sets
    parameters:               # the controller's parameters shown (its control law's, every one)
      - controller
      - h
      - lam
      - s_lim
      - bound
      - q11
      - q12
      - q22
      - mass_max
      - mass_min
      - drag_max
      - beta
      - drift_gain
      - smc_lambda
      - eta
      - phi
      - position_gain
      - velocity_gain
      - integral_gain
      - thrust_forward_min
      - thrust_forward_max
      - thrust_backward_min
      - thrust_backward_max
      - nmpc_horizon
      - nmpc_steps
      - nmpc_weight_x
      - nmpc_weight_v
      - nmpc_weight_a
      - nmpc_max_iterations
      - nmpc_max_solve_time
    message_backlog: 1024     # messages queued per client before its oldest are dropped
    allowed_origins:          # browser Origins let in (scheme://host, any port); none sent: let in
      - https://app.foxglove.dev
      - http://localhost
      - http://127.0.0.1
      - http://[::1]
    allowed_hosts: ['']       # Host names let in besides loopback ones; '': none
    allow_tuning: false       # clients may set the controller's parameters (off: shown only)
    allow_tuning_real_robot: false  # with allow_tuning: also while uwr_station_bridge runs
    service_timeout: 2.0      # s to wait for the controller's parameter services

/**/uwr_station_bridge:
  ros__parameters:
    mode: lockstep            # lockstep | realtime, as the station runs
    control_period: 0.01      # s
    duration: 0.0             # s of simulated time to run (lockstep); 0 runs for ever
    exit_when_done: true      # with a duration: exit 0 once done (ros2 launch then ends the run)
    min_state_subscribers: 1  # lockstep: matched /uwr/state subscribers needed to start
    min_clock_subscribers: 0  # lockstep: matched /clock subscribers needed to start
    start_gate: ''            # lockstep: also wait for this node's /uwr/state subscription (uwr_closed_loop's); '' none
    step_timeout: 1.0         # s of wall time before the station is asked for the step again
    command_source: uwr_controller_node  # the one node whose commands are taken (others: all refused)
    command_timeout: 0.25     # s: realtime, no command for this long sends the station thrust 0
    realtime_priority: 0      # SCHED_FIFO priority 1-99 of every thread; 0: normal scheduling
    station_host: 127.0.0.1   # station address (loopback by default)
    station_port: 7788        # station TCP port
    key_file: ''              # pre-shared key file: 64-256 hex digits, yours, mode 600; required
    heartbeat_period: 0.1     # s between heartbeats
    link_timeout: 0.5         # s without any frame from the station: link down
    max_round_trip: 0.25      # s: a heartbeat round trip over this drops the link
    connect_timeout: 1.0      # s, TCP connect timeout
    reconnect_min: 0.1        # s, first reconnect delay (doubles each failure)
    reconnect_max: 2.0        # s, longest reconnect delay

/**/uwr_fault_relay:              # reliability tests only: one instance per faulted topic
  ros__parameters:
    topic: /uwr/state         # contract topic to fault; its publisher is remapped to <topic>/pre_fault
    consumer: ''              # relay nothing until this node subscribes to the output; '' at once
    drop: 0.0                 # probability a message is dropped
    duplicate: 0.0            # probability a message is sent twice
    reorder: 0.0              # probability a message is held and sent after the next one
    delay: 0.0                # probability a message is sent delay_s late
    delay_s: 0.1              # s a delayed message is late
    seed: 0                   # seed of the fault draws
