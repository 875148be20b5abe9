# The simulated robot: the office world with its emulated devices, and the driver node
# talking to them exactly as it talks to a real SCITOS-G5 (socketcand CAN + SCIP/TCP).
# On the robot, set driver.laser for its scanner: e.g. a URG-04LX on USB is
#   {kind: scip, transport: serial, device: /dev/ttyACM0, range_max_m: 4.0}
# and the SCITOS-G5's S300 is {kind: s300, transport: serial, device: ..., baudrate: 500000}.
# The robot's limits, footprint and laser come from its description, `robot:` (default
# configs/robots/scitos_g5.yaml); the driver clamps cmd_vel to its limits.
# Run: fremen-nav up configs/sim.yaml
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
