# The server beside the SCITOS-G5: the FreMEn map server and the recorder. Its router
# listens for the robot's (configs/robot_scitos.yaml connects to it); the robot's nodes
# and these see one key space.
# Run:  fremen-nav up configs/server_scitos.yaml
#       fremen-nav status --config configs/server_scitos.yaml --expect map_server,recorder,driver,localiser,planner
namespace: robot
robot: configs/robots/scitos_g5.yaml
utc_offset_s: 0           # FILL IN: as on the robot
use_sim_time: false
log_level: info
zenoh:
  router_listen: ["tcp/0.0.0.0:7447"]
  connect: ["tcp/127.0.0.1:7447"]

nodes:
  map_server:
    grid_path: /var/lib/fremen-nav/building.fremen
    seed_map_yaml: /var/lib/fremen-nav/building.yaml   # FILL IN: the first map
    seed_time: "2026-01-05T08:00:00"                   # FILL IN: when it was taken
    publish_period_s: 10.0

  recorder:
    rrd_path: /var/lib/fremen-nav/recording.rrd
    viewer: serve                   # rerun --connect from a laptop
