uint16 model_id                           # 0: unlabeled
uint16 marker_id
geometry_msgs/Point position
float32 size
uint16 params
float32 residual
