# The simulated office with the localiser replaced by a program of one's own:
# examples/odom_localiser.py (dead reckoning, written with zenoh and rosbags alone).
# The launcher runs the command as it runs a built-in node, and restarts it if it dies.
# Run (with zenoh and rosbags installed for python3):
#   fremen-nav map from-sim --out out/office.yaml
#   fremen-nav up configs/examples/sim_odom_localiser.yaml
namespace: robot
robot: configs/robots/scitos_g5.yaml
use_sim_time: true
zenoh:
  router_listen: ["tcp/127.0.0.1:7447"]

nodes:
  sim:
    world_path: configs/office.yaml
    start_time: "2016-03-07T06:00:00"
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
  localiser:
    command: [python3, examples/odom_localiser.py, --connect, "tcp/127.0.0.1:7447",
              --ns, robot, --initial-pose, "0.55,9.75,0.0"]
  planner:
    global_planner: {plugin: astar}
