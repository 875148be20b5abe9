# The real SCITOS-G5, onboard PC: the driver (base over CAN with socketcan, the laser),
# the localiser, the patrol mapper, the planner and the patrol executive. The map server
# and the recorder run on a server (configs/server_scitos.yaml); the onboard router
# connects to the server's, and the nodes on either machine reach the others' keys.
# For one machine, enable map_server here and drop zenoh.router_connect.
#
# Before the first run (see README, "From simulation to the robot"):
#   * bring the CAN interface up:  sudo ip link set can0 up type can bitrate 1000000
#   * set the laser's address below (UST-10LX: 192.168.0.10 out of the box), or choose
#     the S300 block instead;
#   * make a map of the building (fremen-nav import / map import), measure the dock's
#     pose in it and set dock.pose in the robot description (configs/robots/scitos_g5.yaml);
#   * fill in the patrol's waypoints (map frame) and its schedule.
# Run:  fremen-nav up configs/robot_scitos.yaml      Check:  fremen-nav status --config configs/robot_scitos.yaml
namespace: robot
robot: configs/robots/scitos_g5.yaml
utc_offset_s: 0           # FILL IN: the building's time zone, east of UTC (s)
use_sim_time: false       # the robot's clock (keep it NTP-synchronised with the server)
log_level: info
zenoh:
  router_listen: ["tcp/0.0.0.0:7447"]        # the onboard nodes and tools connect here
  router_connect: ["tcp/192.168.1.10:7447"]  # FILL IN: the server's router
  connect: ["tcp/127.0.0.1:7447"]            # where this machine's nodes find a router

nodes:
  driver:
    can:
      interface: socketcan          # the kernel's CAN (python-can); no socketcand needed
      channel: can0
      dbc_path: configs/scitos_g5.dbc   # its identifiers are placeholders: FILL IN the
                                        #   base's real ones (README, "The robot's hardware")
      enable_motors_on_connect: true
      base_timeout_s: 1.0
      cmd_period_s: 0.05
      stamp: frame                  # odometry at the kernel's receive time
    laser:                          # Hokuyo UST-10LX on Ethernet
      kind: scip
      transport: tcp
      host: 192.168.0.10            # FILL IN if changed
      port: 10940
      range_max_m: 10.0
      skip: 1                       # 40 Hz / 2: 20 Hz, plenty for MCL and mapping
      stamp: estimate               # map the sensor's clock onto the robot's
    # laser:                        # or a SICK S300 on RS-422 (laser block in the robot
    #   kind: s300                  #   description: 541 beams, 270 deg, 0.04 s period)
    #   transport: serial
    #   device: /dev/ttyUSB0
    #   baudrate: 500000            # as set in SICK's CDS
    #   s300_inverted: false
    #   stamp: receipt

  map_server:
    enabled: false                  # on the server
    grid_path: /var/lib/fremen-nav/building.fremen

  localiser:
    implementation: mcl             # the only one for a real robot (ground_truth: sim only)
    initial_pose: [0.55, 9.75, 0.0] # FILL IN: on the dock (the robot starts there)
    recent_obstacles_s: 86400.0     # the day's predicted obstacles stay in the field

  mapper:
    mode: patrol
    max_usable_range_m: 5.0

  planner:
    costmap: {lethal_probability: 0.65, inscribed_margin_m: 0.08, inflation_radius_m: 1.0,
              unknown_policy: lethal}
    global_planner:
      plugin: ompl                  # or astar (grid A*, any-angle corners); see README
      planner: rrtconnect
      time_budget_s: 1.0
      refine_time_s: 0.3
      cost_weight: 2.0
    controller: {plugin: dwa, control_period_s: 0.1, safety_margin_m: 0.03}
    recovery: {sequence: [replan_with_scan, rotate, back_up, wait], cycles: 2, wait_s: 5.0}

  patrol:
    waypoints:                      # FILL IN: map frame [x_m, y_m, yaw_rad], in order
      - [3.0, 9.75, 0.0]
      - [7.5, 9.75, 0.0]
    schedule: {period_s: 3600.0, start_hour: 8.0, end_hour: 18.0, weekdays: [0, 1, 2, 3, 4]}
    low_battery_fraction: 0.2

  recorder:
    enabled: false                  # on the server
