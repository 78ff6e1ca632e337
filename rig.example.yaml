# An lbds rig file: the devices `lbds record --rig rig.yaml --out run.mcap` reads.
# Each device names a backend (lbds.acquire.backends) and that backend's settings.
# `lbds emulate SCENARIO --rig-out rig.yaml` writes one like this that points at its emulators.
name: sensorhex
devices:
  fog:                          # Fizoptika VG941-3MD, RS232 (frame format: schemas/fog_vg941_3md.yaml)
    backend: fog_vg941
    port: /dev/ttyUSB0
    baud: 115200
  imu:                          # MicroStrain 3DM-GX1; gain scales are read from its EEPROM
    backend: gx1
    port: /dev/ttyUSB1
    baud: 115200                # 333 Hz raw-sensor replies need 115200 (the default 38400 carries 167 Hz)
  mocap:                        # OptiTrack Motive over NatNet
    backend: natnet
    server: 192.168.0.106       # the Motive PC
    local: 192.168.0.100        # this PC's address on that network
    command_port: 1510
    data_port: 1511
    multicast: 239.255.42.99    # or null for unicast
  camera:                       # any GenICam camera (GigE Vision / USB3 Vision) through Aravis
    backend: aravis
    device: null                # Aravis device id ("Vendor-Model-Serial"); null = the first found
    pixel_format: Mono8
    exposure_s: 0.030
    gain_db: 0.0
    frame_rate_hz: 15
    trigger: free_run           # or hardware
    exposure_latency_frames: 2  # --adaptive-exposure: a new exposure counts from the 2nd frame after it
calibration:                    # optional; stored as the recording's lbds.calibration record
                                # (lbds record --adaptive-exposure needs camera_matrix and R_camera_fog or _imu)
  camera_matrix: [[1720.43, 0.0, 639.5], [0.0, 1720.43, 479.5], [0.0, 0.0, 1.0]]
  lens_model: radtan            # pinhole | radtan (OpenCV k1 k2 p1 p2 [k3]) | fisheye (k1..k4)
  distortion: [0.0, 0.0, 0.0, 0.0, 0.0]
  line_delay_s: 0.0             # rolling shutter: row-to-row exposure delay; 0 = global shutter
  image_size: [1280, 960]
  R_camera_fog: [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
  R_camera_imu: [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]
  R_camera_body: [[1, 0, 0], [0, -1, 0], [0, 0, -1]]
# calibration_files:            # optional: lbds calibrate's outputs (relative to this file),
#   - camera.yaml               # laid over calibration: in order
#   - rig-calibration.yaml
compression: zstd               # optional: the chunks' codec: zstd (= zstd:1, the default), zstd:LEVEL (1-22),
                                # lz4 or none (lbds record --compression overrides it)
