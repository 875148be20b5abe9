# {ns}/nav/status: the planner's state for the current goal.
uint8 IDLE = 0
uint8 PLANNING = 1
uint8 FOLLOWING = 2
uint8 RECOVERING = 3
uint8 SUCCEEDED = 4
uint8 FAILED = 5
uint8 CANCELLED = 6
std_msgs/Header header
string goal_id
uint8 state
# Typed failure when state is FAILED: start_occupied, goal_occupied, no_path, timeout, stuck,
# no_contact (a move onto the charger found no contact).
string failure
uint32 recoveries
string message
