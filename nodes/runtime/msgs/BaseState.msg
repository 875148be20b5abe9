# {ns}/base/state: the SCITOS-G5 base as its CAN status frames report it.
std_msgs/Header header
bool motors_enabled
bool estop_button
# Set when an e-stop was seen; stays set until it is reset explicitly.
bool estop_latched
bool bumper
bool free_run
bool stall
bool bus_error
bool charging
bool docked
# The raw motor-status bit field, for diagnostics.
uint16 motor_status_bits
