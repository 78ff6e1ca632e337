# One NatNet frame of data (message id 7) as Motive sent it (topic /mocap/frame).
std_msgs/Header header           # stamp: host receive time (kernel SO_TIMESTAMPNS); frame_id: "mocap_world"
string natnet_version            # e.g. "3.0.0.0", from the server's SERVERINFO
uint32 frame_number
uint32 timecode
uint32 timecode_subframe
float64 timestamp_s              # Motive's software timestamp, seconds
uint64 stamp_camera_mid_exposure # high-resolution clock ticks (NatNet 3.0+, else 0)
uint64 stamp_data_received
uint64 stamp_transmit
uint64 hires_clock_hz            # high-resolution clock frequency from SERVERINFO (0 if none)
uint16 params
lbds_msgs/NatNetRigidBody[] rigid_bodies
lbds_msgs/NatNetMarker[] labeled_markers
