# One sample of the 1-D rail's cart encoder and controller (topic /rail/encoder).
std_msgs/Header header           # stamp: host receive time; frame_id: "rail"
uint64 sample_index              # the controller's sample counter (device time = this / rate)
int64 counts                     # quadrature encoder counts
float64 position_m               # counts × metres per count
float64 velocity_setpoint_m_s    # the controller's commanded speed
uint32 trigger_count             # camera triggers issued so far
