# The simulated office with the whole stack: the simulator (the base over CAN and the
# laser, on loopback), the driver, the FreMEn map server, the localiser, the patrol
# mapper, the planner, the patrol executive and the recorder. It mirrors the robot's
# configs (configs/robot_scitos.yaml + configs/server_scitos.yaml) with the simulator
# in place of the hardware: the driver reads the same codecs over loopback.
# First write the office as a seed map (once):
#   fremen-nav map from-sim --out out/office.yaml
# Run:  fremen-nav up configs/sim_office.yaml      Check:  fremen-nav status --config configs/sim_office.yaml
namespace: robot
robot: configs/robots/scitos_g5.yaml
utc_offset_s: 0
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
            stamp: device}

  map_server:
    grid_path: out/office.fremen
    seed_map_yaml: out/office.yaml
    seed_time: "2016-03-07T06:00:00"
    publish_period_s: 10.0

  localiser:
    implementation: mcl             # or ground_truth: the simulator's pose, no error
    initial_pose: [0.55, 9.75, 0.0] # on the dock

  mapper:
    mode: patrol
    max_usable_range_m: 5.0

  planner:
    costmap: {lethal_probability: 0.65, inscribed_margin_m: 0.08, inflation_radius_m: 1.0,
              unknown_policy: lethal}
    global_planner: {plugin: ompl, planner: rrtconnect, time_budget_s: 1.0,
                     refine_time_s: 0.3, cost_weight: 2.0}   # or {plugin: astar}
    controller: {plugin: dwa, control_period_s: 0.1, safety_margin_m: 0.03}

  patrol:
    waypoints:
      - [3.0, 9.75, 0.0]
      - [7.5, 9.75, 0.0]
      - [7.5, 7.5, -1.5708]             # office_a, through its door
      - [15.0, 9.75, 0.0]
    schedule: {period_s: 600.0, start_hour: 6.0, end_hour: 19.0, weekdays: [0, 1, 2, 3, 4]}

  recorder:
    rrd_path: out/sim_office.rrd
    viewer: none                        # serve: a live viewer (rerun --connect)
