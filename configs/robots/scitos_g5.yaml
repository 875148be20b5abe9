# The robot description: one file that every node and the simulator read.
# A MetraLabs SCITOS-G5 with a Hokuyo UST-10LX. A stack config names it with
#   robot: configs/robots/scitos_g5.yaml
# Frames: base_link is the point midway between the drive wheels on the floor, x forward.
name: scitos_g5

footprint:
  radius_m: 0.35            # the base is round: the circle the controller and costmap use
  length_m: 0.70            # the rectangle of SE(2) collision checks, along base_link x
  width_m: 0.60

wheels:
  track_m: 0.60             # distance between the drive wheels
  radius_m: 0.0825

limits:                     # what the base accepts; cmd_vel is clamped to these
  max_speed_mps: 0.6
  max_reverse_speed_mps: 0.3
  max_yaw_rate_radps: 1.0
  max_accel_mps2: 0.5
  max_decel_mps2: 1.0
  max_yaw_accel_radps2: 1.5

laser:                      # Hokuyo UST-10LX, 0.15 m ahead of the axle
  mount: [0.15, 0.0, 0.0]   # x_m, y_m, yaw_rad in base_link
  frame_id: laser
  num_beams: 1081
  fov_rad: 4.71238898038469
  range_min_m: 0.06
  range_max_m: 10.0
  scan_period_s: 0.025
# laser:                    # or a SICK S300 (the driver's laser.kind: s300)
#   mount: [0.15, 0.0, 0.0]
#   frame_id: laser
#   num_beams: 541
#   fov_rad: 4.71238898038469
#   range_min_m: 0.1
#   range_max_m: 30.0
#   scan_period_s: 0.04

dock:                       # the charging station in the map frame, and how to leave it
  pose: [0.55, 9.75, 0.0]   # base_link on the charger (the simulated office's dock; on
                            #   the robot, FILL IN its pose in the building's map)
  undock_distance_m: 0.6
  tolerance_m: 0.1          # the charger makes contact within this of the dock pose
  yaw_tolerance_rad: 0.2

odometry:                   # the wheel odometry's error: the localiser's motion model
  # nav2_amcl's alpha1..alpha4, variances per squared motion of each filter update (the
  # localiser updates every 0.1 m or 0.1 rad). Translation: 1 cm per sqrt(m) driven (the
  # simulated base's wheels, configs/office.yaml sim.odometry), i.e. alpha3 =
  # 1e-4 m^2/m / 0.1 m. On a real base, measure it (drive a known straight line several
  # times) and put it here. Rotation keeps the localiser's prior.
  alpha1: 0.05              # rotation from rotation (rad^2/rad^2)
  alpha2: 0.05              # rotation from translation (rad^2/m^2)
  alpha3: 0.001             # translation from translation (m^2/m^2)
  alpha4: 0.05              # translation from rotation (m^2/rad^2)
