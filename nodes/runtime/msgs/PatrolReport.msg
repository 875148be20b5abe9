# {ns}/patrol/report: one per patrol; Table I's figures come from these.
std_msgs/Header header
uint32 patrol_id
builtin_interfaces/Time start
builtin_interfaces/Time end
float64 distance_m
float64 average_speed_mps
uint32 recovery_events
uint32 planning_failures
uint32 waypoints_visited
uint32 waypoints_missed
# Which map the patrol navigated with, e.g. "fremen order=2 t=1458518400".
string map_used
# Whether the straight move onto the charger succeeded at the end.
bool docked
# What the map server did with this patrol's map ({ns}/map/events), when it said so in time.
bool patrol_map_judged
bool patrol_map_accepted
float64 patrol_map_score
string patrol_map_result
