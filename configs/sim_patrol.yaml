# The simulated robot on patrol: sim + driver, the FreMEn map server, the localiser, the
# patrol mapper, the planner and the patrol executive.
# First write the office as a seed map, and its floor plan as the mapper's anchor (once):
#   fremen-nav map from-sim --out out/office.yaml
#   fremen-nav map from-sim --floor-plan --out out/floor_plan.yaml
# Run: fremen-nav up configs/sim_patrol.yaml
namespace: robot
utc_offset_s: 0         # the world's time zone, as in office.yaml: what a naive ISO time means
use_sim_time: true
log_level: info
zenoh:
  router_listen: ["tcp/127.0.0.1:7447"]

nodes:
  sim:
    world_path: configs/office.yaml
    start_time: "2016-03-07T06:00:00"   # a Monday morning, the world's local time
    real_time_factor: 1.0
    seed: 0
    can_port: 29536
    laser_port: 10940

  driver:
    can: {interface: socketcand, channel: vcan0, host: 127.0.0.1, port: 29536}
    laser: {kind: scip, transport: tcp, host: 127.0.0.1, port: 10940, range_max_m: 10.0,
            stamp: device}          # the simulated sensor's clock is the sim's

  map_server:
    grid_path: out/office.fremen
    seed_map_yaml: out/office.yaml
    seed_time: "2016-03-07T06:00:00"
    publish_period_s: 10.0

  localiser:
    initial_pose: [0.55, 9.75, 0.0]     # on the dock
    recent_obstacles_s: 86400.0         # the day's predicted obstacles stay in the field

  mapper:
    mode: patrol
    max_usable_range_m: 5.0             # far grazing beams smear walls and cross them
    anchor_map_yaml: out/floor_plan.yaml  # the walls that never move pin each patrol map

  planner:                              # footprint, limits and laser mount: the robot's
    costmap:
      lethal_probability: 0.65          # p >= this is an obstacle; below, p scales the cost
      inscribed_margin_m: 0.08          # lethal within the robot's radius + this
      inflation_radius_m: 1.0
      unknown_policy: lethal            # lethal | free | cost (unknown_probability)
    global_planner:
      plugin: ompl                      # planner.plugins.GLOBAL_PLANNERS
      planner: rrtconnect               # rrtconnect | rrtstar | informedrrtstar | prmstar | bitstar
      state_space: r2                   # r2 | se2
      time_budget_s: 1.0
      refine_time_s: 0.3
      cost_weight: 2.0
    controller:
      plugin: dwa                       # planner.plugins.CONTROLLERS
      control_period_s: 0.1             # 10 Hz of the node's clock (sim time here)
      safety_margin_m: 0.03
    recovery:
      sequence: [replan_with_scan, rotate, back_up, wait]
      cycles: 2
      wait_s: 5.0
    progress_time_allowance_s: 10.0
    blocked_timeout_s: 2.0

  patrol:                               # the dock is the robot's
    waypoints:                          # map frame [x_m, y_m, yaw_rad]
      - [3.0, 9.75, 0.0]
      - [7.5, 9.75, 0.0]
      - [7.5, 7.5, -1.5708]             # office_a, through its door
      - [15.0, 9.75, 0.0]
    schedule: {period_s: 600.0, start_hour: 6.0, end_hour: 19.0, weekdays: [0, 1, 2, 3, 4]}
    low_battery_fraction: 0.2
