int32 id
string name
geometry_msgs/Point position              # metres, Motive's world frame (y up)
geometry_msgs/Quaternion orientation
float32 mean_error                        # mean marker error, metres
bool tracking_valid
