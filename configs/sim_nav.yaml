# The simulated robot localising and mapping: sim + driver (as in configs/sim.yaml), the
# FreMEn map server seeded with the office's ground truth, the MCL localiser and the
# patrol mapper. Before the first run, write the seed map:
#   fremen-nav map from-sim --out out/office_map.yaml
# then:  fremen-nav up configs/sim_nav.yaml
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
    can_channel: vcan0
    laser_port: 10940
    tick_period_s: 0.02
    cmd_timeout_s: 0.5
    warp_when_docked_s: 0.0             # e.g. 600: skip ahead 10 min when idle on the dock
    warp_idle_s: 60.0
    laser_drop_period_s: 0.0
    max_stack_lag_s: 2.0                # the clock slows to 1x while the localiser lags this far (0: never)

  driver:
    can:
      interface: socketcand
      channel: vcan0
      host: 127.0.0.1
      port: 29536
      enable_motors_on_connect: true
      base_timeout_s: 1.0
      cmd_period_s: 0.05
      stamp: frame                      # odometry at its CAN frame's timestamp
    laser:
      enabled: true
      kind: scip                        # scip (Hokuyo SCIP 2.0) | s300 (SICK S300 telegrams)
      transport: tcp                    # tcp (host/port) | serial (device/baudrate)
      host: 127.0.0.1
      port: 10940
      # device: /dev/ttyACM0            # serial: a URG-04LX (gets the SCIP2.0 handshake)
      # baudrate: 115200                #   or an S300 on RS-422, e.g. 500000 as set in CDS
      range_max_m: 10.0                 # the UST-10LX's rated range; beyond it: +inf
      stale_periods: 3.0                # no scan for 3 scan periods: reopen the link
      stamp: device                     # the simulated sensor's clock is the sim's (a real
                                        #   sensor: estimate)
      # cluster: 1                      # SCIP MD cluster count (scip only)
      # read_timeout_s: 0.02
      # s300_inverted: false            # the S300 is mounted upside down
    watchdog_timeout_s: 0.5
    reconnect_initial_s: 0.1
    reconnect_max_s: 2.0
    state_period_s: 0.5

  map_server:
    grid_path: out/sim_office.fremen
    seed_map_yaml: out/office_map.yaml
    seed_time: "1457330400"             # 2016-03-07T06:00:00 UTC, the sim's start
    order: 2
    publish_period_s: 2.0               # under sim time the first map goes out on this timer

  localiser:
    initial_pose: [0.55, 9.75, 0.0]     # the dock (configs/office.yaml), where the sim starts
    initial_std: [0.1, 0.1, 0.05]
    global_localisation: false
    pose_period_s: 0.1
    particles_period_s: 1.0
    # mcl: the shipped defaults (fremen.localisation.localiser.default_mcl)

  mapper:
    mode: patrol
    insert_min_d_m: 0.1
    insert_min_a_rad: 0.1
    max_usable_range_m: 5.0             # far grazing beams smear walls by a cell
    max_yaw_rate_radps: 0.2             # skip scans while turning fast
    still_time_s: 2.0                   # §III-B: send the map once the robot stands still
    align: true                         # local scan-to-map alignment of small pose noise
    integrate: true

  recorder:                             # everything on robot/** into rerun: raw bytes + views
    rrd_path: out/sim_nav.rrd           # rerun out/sim_nav.rrd; fremen-nav replay out/sim_nav.rrd
    viewer: none                        # serve | spawn | auto: a live viewer too
