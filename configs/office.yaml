# The simulated office: a 40 m x 20 m floor modelled on Witham Wharf (Krajník et al.,
# IROS 2016, §V-A). Map frame: x east, y north, metres, yaw CCW radians.
#
#  y=20 +-----------------+-------------------------+-----------------+
#       |  meeting_room   |      open_office        |  seminar_room   |
#       |   (table)       |  (4 desk rows)         ==fire door        |
#  y=11 |                 +-[8 cupboards, 0.5 deep]-+                 |
# y=10.5+---door----------+ cupboard fronts  +-door-+-----door--------+
#       |D  corridor 1.5 m wide, x 0..40                              |
#  y=9  +------door-+---------door-+----door----+-----door------------+
#       | office_a  |  office_b    |    lab     |    kitchen          |
#  y=0  +-----------+--------------+------------+---------------------+
#       x=0        10             20           30                   40
# D = charging station at the corridor's west end.
#
# Schedules are probabilities of "open" (doors), "moved" (chairs) or "a walk starts in
# this slot" (people), as step changes [hour, p] over local time; `weekday` is Mon-Fri,
# `weekend` Sat-Sun, and mon..sun override single days (weekly routines).
# Steps lie on a 15-minute grid.

world:
  name: witham_wharf_office
  start: "2016-03-07T06:00:00"   # a Monday, local time
  utc_offset_s: 0                # Lincoln, UK, in winter
  seed: 2016
  bounds_m: [0.0, 0.0, 40.0, 20.0]

dock:
  pose: [0.55, 9.75, 0.0]        # base_link on the charger, facing east down the corridor

profiles:
  cupboard:                      # §V-A: open in working hours, closed at night/weekends
    weekday: [[0, 0.03], [8, 0.92], [18, 0.03]]
    weekend: [[0, 0.03]]
  office_door:
    weekday: [[0, 0.02], [7.5, 0.5], [9, 0.85], [12, 0.6], [13, 0.85], [17.5, 0.4], [19, 0.02]]
    weekend: [[0, 0.02], [10, 0.1], [16, 0.02]]
  part_time_office:              # occupied on Mondays, Wednesdays and Fridays only
    weekday: [[0, 0.02]]
    mon: [[0, 0.02], [9, 0.8], [17, 0.02]]
    wed: [[0, 0.02], [9, 0.8], [17, 0.02]]
    fri: [[0, 0.02], [9, 0.8], [17, 0.02]]
  lab_door:
    weekday: [[0, 0.05], [8.5, 0.95], [17.5, 0.05]]
    weekend: [[0, 0.05]]
  kitchen_door:                  # usually propped open, a cleaner shuts it at night
    weekday: [[0, 0.5], [7, 0.9], [20, 0.5]]
  meeting_door:                  # shut during the Tuesday and Thursday group meetings
    weekday: [[0, 0.05], [8, 0.8], [18, 0.05]]
    weekend: [[0, 0.05]]
    tue: [[0, 0.05], [8, 0.8], [10, 0.1], [12, 0.8], [18, 0.05]]
    thu: [[0, 0.05], [8, 0.8], [10, 0.1], [12, 0.8], [18, 0.05]]
  seminar_door:                  # open for the Wednesday afternoon seminar
    weekday: [[0, 0.02]]
    wed: [[0, 0.02], [13, 0.9], [16, 0.02]]
  fire_door:
    weekday: [[0, 0.05], [9, 0.3], [17, 0.05]]
    weekend: [[0, 0.02]]
  chair_moves:
    weekday: [[0, 0.05], [8, 0.7], [18, 0.2], [20, 0.05]]
    weekend: [[0, 0.05]]
  walks:
    weekday: [[0, 0.0], [8, 0.6], [12, 0.9], [14, 0.6], [18, 0.05], [20, 0.0]]
    weekend: [[0, 0.0], [10, 0.1], [16, 0.0]]

rooms:
  - {name: corridor, rect_m: [0.0, 9.0, 40.0, 10.5]}
  - {name: office_a, rect_m: [0.0, 0.0, 10.0, 9.0]}
  - {name: office_b, rect_m: [10.0, 0.0, 20.0, 9.0]}
  - {name: lab, rect_m: [20.0, 0.0, 30.0, 9.0]}
  - {name: kitchen, rect_m: [30.0, 0.0, 40.0, 9.0]}
  - {name: meeting_room, rect_m: [0.0, 10.5, 12.0, 20.0]}
  - {name: open_office, rect_m: [12.0, 10.5, 28.0, 20.0]}
  - {name: seminar_room, rect_m: [28.0, 10.5, 40.0, 20.0]}

walls:                           # [x0, y0, x1, y1]; doorways are gaps closed by `doors`
  # outline
  - [0.0, 0.0, 40.0, 0.0]
  - [40.0, 0.0, 40.0, 20.0]
  - [40.0, 20.0, 0.0, 20.0]
  - [0.0, 20.0, 0.0, 0.0]
  # corridor, south side (doorways 7-8, 17-18, 24-25, 33-34)
  - [0.0, 9.0, 7.0, 9.0]
  - [8.0, 9.0, 17.0, 9.0]
  - [18.0, 9.0, 24.0, 9.0]
  - [25.0, 9.0, 33.0, 9.0]
  - [34.0, 9.0, 40.0, 9.0]
  # corridor, north side (doorways 9-10, 22-23, 31-32; cupboards 12-20)
  - [0.0, 10.5, 9.0, 10.5]
  - [10.0, 10.5, 12.0, 10.5]
  - [20.0, 10.5, 22.0, 10.5]
  - [23.0, 10.5, 31.0, 10.5]
  - [32.0, 10.5, 40.0, 10.5]
  # partitions
  - [10.0, 0.0, 10.0, 9.0]
  - [20.0, 0.0, 20.0, 9.0]
  - [30.0, 0.0, 30.0, 9.0]
  - [12.0, 11.0, 12.0, 20.0]
  - [28.0, 10.5, 28.0, 15.0]     # fire doorway 15-16
  - [28.0, 16.0, 28.0, 20.0]

boxes:                           # static furniture, [xmin, ymin, xmax, ymax]
  - {name: charger, rect_m: [0.0, 9.5, 0.12, 10.0]}
  - {name: desk_a1, rect_m: [1.0, 1.0, 3.0, 1.8]}
  - {name: desk_a2, rect_m: [5.0, 1.0, 7.0, 1.8]}
  - {name: shelf_a, rect_m: [0.0, 5.0, 0.4, 8.0]}
  - {name: desk_b1, rect_m: [12.0, 1.0, 14.0, 1.8]}
  - {name: desk_b2, rect_m: [15.0, 6.0, 17.0, 6.8]}
  - {name: bench_lab1, rect_m: [21.0, 1.0, 29.0, 1.8]}
  - {name: bench_lab2, rect_m: [21.0, 4.0, 25.0, 4.8]}
  - {name: counter, rect_m: [36.0, 0.0, 40.0, 0.6]}
  - {name: kitchen_table, rect_m: [34.0, 4.0, 36.0, 5.2]}
  - {name: meeting_table, rect_m: [3.0, 14.0, 8.0, 16.0]}
  - {name: desks_o1, rect_m: [14.0, 13.0, 18.0, 14.0]}
  - {name: desks_o2, rect_m: [14.0, 16.0, 18.0, 17.0]}
  - {name: desks_o3, rect_m: [21.0, 13.0, 25.0, 14.0]}
  - {name: desks_o4, rect_m: [21.0, 16.0, 25.0, 17.0]}
  - {name: lectern, rect_m: [33.0, 18.0, 34.0, 18.6]}
  - {name: seminar_tables, rect_m: [30.0, 13.0, 38.0, 13.6]}

cupboards:                       # 8 cupboards, 1 m wide x 0.5 m deep, fronts on the corridor
  profile: cupboard
  slot_s: 1200
  items:
    - {name: cupboard_1, rect_m: [12.0, 10.5, 13.0, 11.0], front: south}
    - {name: cupboard_2, rect_m: [13.0, 10.5, 14.0, 11.0], front: south}
    - {name: cupboard_3, rect_m: [14.0, 10.5, 15.0, 11.0], front: south}
    - {name: cupboard_4, rect_m: [15.0, 10.5, 16.0, 11.0], front: south}
    - {name: cupboard_5, rect_m: [16.0, 10.5, 17.0, 11.0], front: south}
    - {name: cupboard_6, rect_m: [17.0, 10.5, 18.0, 11.0], front: south}
    - {name: cupboard_7, rect_m: [18.0, 10.5, 19.0, 11.0], front: south}
    - {name: cupboard_8, rect_m: [19.0, 10.5, 20.0, 11.0], front: south}

doors:                           # hinged leaves, swinging 90 degrees into the room
  - {name: door_office_a, closed_m: [7.0, 9.0, 8.0, 9.0], open_m: [7.0, 9.0, 7.0, 8.0], profile: office_door}
  - {name: door_office_b, closed_m: [17.0, 9.0, 18.0, 9.0], open_m: [18.0, 9.0, 18.0, 8.0], profile: part_time_office}
  - {name: door_lab, closed_m: [24.0, 9.0, 25.0, 9.0], open_m: [24.0, 9.0, 24.0, 8.0], profile: lab_door}
  - {name: door_kitchen, closed_m: [33.0, 9.0, 34.0, 9.0], open_m: [34.0, 9.0, 34.0, 8.0], profile: kitchen_door, slot_s: 1800}
  - {name: door_meeting, closed_m: [9.0, 10.5, 10.0, 10.5], open_m: [10.0, 10.5, 10.0, 11.5], profile: meeting_door}
  - {name: door_open_office, closed_m: [22.0, 10.5, 23.0, 10.5], open_m: [22.0, 10.5, 22.0, 11.5], profile: office_door}
  - {name: door_seminar, closed_m: [31.0, 10.5, 32.0, 10.5], open_m: [32.0, 10.5, 32.0, 11.5], profile: seminar_door}
  - {name: door_fire, closed_m: [28.0, 15.0, 28.0, 16.0], open_m: [28.0, 16.0, 29.0, 16.0], profile: fire_door, slot_s: 1800}

chairs:                          # position 0 is home
  - {name: chair_a, positions_m: [[2.0, 2.3], [4.0, 3.0], [2.5, 4.0]], profile: chair_moves}
  - {name: chair_b, positions_m: [[13.0, 2.3], [13.5, 4.0]], profile: chair_moves}
  - {name: chair_lab, positions_m: [[23.0, 2.3], [26.0, 3.0], [22.0, 5.3]], profile: chair_moves}
  - {name: chair_kitchen, positions_m: [[35.0, 3.5], [37.0, 4.5]], profile: chair_moves}
  - {name: chair_meeting, positions_m: [[5.5, 13.4], [9.0, 13.0], [2.4, 15.0]], profile: chair_moves}
  - {name: chair_office, positions_m: [[16.0, 14.5], [19.0, 15.0], [23.0, 14.5]], profile: chair_moves}

people:                          # short walks along polylines during working hours
  - name: person_1
    speed_mps: 1.1
    slot_s: 600
    profile: walks
    paths_m:
      - [[1.5, 9.75], [38.5, 9.75]]
      - [[5.0, 4.0], [7.5, 8.5], [7.5, 9.75], [33.5, 9.75], [33.5, 7.0], [35.0, 6.0]]
  - name: person_2
    speed_mps: 1.0
    slot_s: 600
    profile: walks
    paths_m:
      - [[24.5, 6.0], [24.5, 9.75], [22.5, 9.75], [22.5, 12.0], [20.0, 12.2], [20.0, 18.5]]
      - [[22.5, 12.0], [22.5, 9.75], [9.5, 9.75], [9.5, 12.0], [6.0, 12.5]]
  - name: person_3
    speed_mps: 1.2
    slot_s: 600
    profile: walks
    paths_m:
      - [[34.0, 15.0], [29.5, 14.5], [29.5, 12.0], [31.5, 11.5], [31.5, 9.75], [33.5, 9.75], [33.5, 7.0], [33.0, 3.0], [37.0, 2.5]]
      - [[17.5, 4.0], [17.5, 9.75], [9.5, 9.75], [9.5, 12.0], [6.0, 12.5]]

sim:                             # simulation only; the robot itself is configs/robots/*.yaml
  step_s: 0.02                   # physics step
  bumper_latches: true           # a bump stops the motors until an e-stop reset
  odometry:                      # wheel-odometry error model
    trans_var_m2_per_m: 1.0e-4
    rot_var_rad2_per_rad: 1.0e-4
    rot_var_rad2_per_m: 2.5e-5
    scale_error: 0.002
    yaw_drift_rad_per_m: 0.001
  battery:
    capacity_wh: 1440.0
    idle_power_w: 40.0
    drive_power_w: 60.0
    charge_power_w: 300.0
    voltage_empty_v: 23.0
    voltage_full_v: 28.8
  laser_noise_sigma_m: 0.01      # Gaussian range noise of the simulated laser
