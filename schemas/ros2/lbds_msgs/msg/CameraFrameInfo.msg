# Per-buffer metadata of a GenICam camera (topic /camera/frame_info), one per /camera/image_raw
# message with the same header.stamp and MCAP sequence number (= frame_id).
std_msgs/Header header           # stamp: host receive time; frame_id: "camera_optical"
uint64 frame_id                  # the camera's own frame counter (GenICam buffer frame id)
uint64 device_timestamp          # the camera's timestamp, in ticks of timestamp_tick_hz
uint64 timestamp_tick_hz         # tick frequency of device_timestamp (e.g. 1000000000)
uint64 system_timestamp_ns       # host time at which the driver stamped the buffer
float64 exposure_s               # exposure time reported by the camera
float64 gain_db                  # analogue gain reported by the camera
float64 frame_rate_hz            # configured (nominal) frame rate; 0 when externally triggered
string trigger_mode              # "free_run" or "hardware"
string pixel_format              # GenICam PFNC name, e.g. "Mono8"
bool incomplete                  # the buffer arrived with missing packets
uint32 missing_packets           # packets the transport lost in this buffer
