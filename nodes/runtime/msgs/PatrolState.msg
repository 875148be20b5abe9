# {ns}/patrol/state: starts and stops patrol mapping (§III-A).
uint8 IDLE = 0
uint8 UNDOCKING = 1
uint8 PATROLLING = 2
uint8 RETURNING = 3
uint8 DOCKING = 4
uint8 PAUSED = 5
std_msgs/Header header
uint32 patrol_id
uint8 state
bool mapping
