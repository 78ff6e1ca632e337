"""Calibrating a real rig: the camera's intrinsics and lens (:mod:`.intrinsics`) from views of a
target (:mod:`.targets`, :mod:`.detections`), and each gyro's rotation, time offset and bias
against the camera (:mod:`.camera_imu`).
"""
