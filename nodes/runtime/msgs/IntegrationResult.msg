# Reply of {ns}/map/integrate, and each sample of {ns}/map/events: what the map server did
# with a patrol map (§III-C).
std_msgs/Header header
# The submitted patrol map's own stamp (its patrol's end), to match a result to its patrol.
builtin_interfaces/Time map_stamp
bool accepted
# Anomaly score against the map predicted for the patrol map's time, in [0, 1]; NaN if none.
float64 score
# Its two parts: the share of the patrol map's structure the model cannot explain, and the
# share of the model's sure structure, seen by the patrol, that the patrol map lacks.
float64 unexplained
float64 missing
string reason
# Maps integrated from a promoted alternative hypothesis (0 when none was promoted).
uint32 promoted
# Maps in the pending alternative hypothesis after this one.
uint32 hypothesis_maps
uint32 cells_observed
# Maps in the model after this one.
uint32 maps_integrated
