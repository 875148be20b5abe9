# Reply of {ns}/map/integrate: what the map server did with a patrol map (§III-C).
std_msgs/Header header
bool accepted
# Anomaly score against the map predicted for the patrol map's time, in [0, 1]; NaN if none.
float64 score
string reason
# Maps integrated from a promoted alternative hypothesis (0 when none was promoted).
uint32 promoted
# Maps in the pending alternative hypothesis after this one.
uint32 hypothesis_maps
uint32 cells_observed
