# One frame of the Fizoptika VG941-3MD fibre-optic gyro (topic /fog). The wire format is
# declared in schemas/fog_vg941_3md.yaml.
std_msgs/Header header           # stamp: host receive time (read return); frame_id: "fog"
uint16 counter                   # the FOG's sample counter as on the wire
uint64 counter_unwrapped         # counter unwrapped from 16 bits (device time = this / 600 Hz)
int32[3] angle_counts            # raw integrated angles about the FOG's x, y, z axes
float64[3] angle_rad             # angle_counts × the declared scale
bool checksum_ok
