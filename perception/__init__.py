"""perception: the cage's marker in camera frames -> the docking state with an interval.

Modules (import what you need; nothing heavy is imported here):
    config       settings from configs/camera.toml, cage.toml [marker], perception.toml
    config_io    typed, range-checked TOML tables (errors name file and key)
    markers      the cage's markers (MarkerSpec, MarkerSet) and their layout checks
    geometry     cage / body / camera / marker frames
    detection    AprilTag 36h11 (cv2.aruco, nested tags) and QR (cv2.QRCodeDetector) corners
    pose         one PnP over all tags' corners (IPPE for one) + 4-DOF refinement + rejection
    filter       filterpy Kalman filter over pose and cage-frame rates
    sensors      gyro yaw rate and DVL velocity samples as filter measurements
    interval     the observation interval (Estimate), widening while lost, timeout
    frames       frame validation and Frame payload decoding
    pipeline     Perception: frame -> Estimate (pure of I/O)
    calibration  the measurement-noise model fitted from measured errors
    evaluation   coverage and errors along simulated docking runs
    bands        widths and coverage by distance band (nose position)
    node         the zenoh node (rovshield node perception)
"""
