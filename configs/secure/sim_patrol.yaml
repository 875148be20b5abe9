# The simulated patrol (configs/sim_patrol.yaml) on a router that admits only the
# stack's identities, over TLS, under the stack's access rules (nodes/runtime/security.py):
# only the planner may publish robot/cmd_vel, only the mapper may send a patrol map
# (robot/map/integrate, robot/patrol_map), only the map server answers for the map.
#
# First make the credentials (never commit them): a random password per node and
# outside user (observer, operator, replay), a CA and the router's certificate:
#   fremen-nav secure init out/secure
#   fremen-nav map from-sim --out out/office.yaml
#   fremen-nav up configs/secure/sim_patrol.yaml
# An outside client joins as one of the users of out/secure/users.txt, e.g. `observer`
# (read-only), with transport/auth/usrpwd/{user,password} and the CA as
# transport/link/tls/root_ca_certificate; a session without them cannot connect.
namespace: robot
utc_offset_s: 0
use_sim_time: true
log_level: info
stamp_window_s: [60.0, 5.0]   # sensor data an hour old or from the future is dropped
zenoh:
  router_listen: ["tls/localhost:7447"]
  security:
    users_file: out/secure/users.txt
    access_control: true
    tls_ca_certificate: out/secure/ca.pem
    tls_router_certificate: out/secure/router.pem
    tls_router_private_key: out/secure/router.key

nodes:
  sim:
    world_path: configs/office.yaml
    start_time: "2016-03-07T06:00:00"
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
    initial_pose: [0.55, 9.75, 0.0]
    pose_path: out/localiser.pose
  mapper:
    mode: patrol
    max_usable_range_m: 5.0
  planner: {}
  patrol:
    waypoints:
      - [3.0, 9.75, 0.0]
      - [7.5, 9.75, 0.0]
      - [7.5, 7.5, -1.5708]
      - [15.0, 9.75, 0.0]
    schedule: {period_s: 600.0, start_hour: 6.0, end_hour: 19.0, weekdays: [0, 1, 2, 3, 4]}
