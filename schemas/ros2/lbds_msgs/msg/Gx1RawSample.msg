# One raw-sensor reply (command 0x01) of the MicroStrain 3DM-GX1 (topic /imu/raw).
# Physical values use the gain scales read from the device's EEPROM (stored in the rig record):
# physical = counts / (32768000 / gain_scale).
std_msgs/Header header           # stamp: host receive time (read return); frame_id: "imu"
uint8 command                    # reply header byte (echo of the command)
uint16 timer_ticks               # the GX1 timer as on the wire (6.5536 ms per tick)
uint64 timer_ticks_unwrapped     # unwrapped from 16 bits (device time = this × 6.5536 ms)
int16[3] mag_counts
int16[3] accel_counts
int16[3] gyro_counts
float64[3] magnetic_field_gauss
float64[3] acceleration_g
float64[3] angular_velocity_rad_s
bool checksum_ok
