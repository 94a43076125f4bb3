"""perception: the cage's marker in camera frames -> the docking state with an interval.

Modules (import what you need; nothing heavy is imported here):
    config       settings from configs/camera.toml, cage.toml [marker], perception.toml
    geometry     cage / body / camera / marker frames
    detection    AprilTag 36h11 (cv2.aruco) and QR (cv2.QRCodeDetector) corners
    pose         solvePnP (IPPE_SQUARE) + 4-DOF refinement + rejection
    filter       filterpy Kalman filter over pose and cage-frame rates
    sensors      gyro yaw rate and DVL velocity samples as filter measurements
    interval     the observation interval (Estimate), widening while lost, timeout
    frames       frame validation and Frame payload decoding
    pipeline     Perception: frame -> Estimate (pure of I/O)
    calibration  the measurement-noise model fitted from measured errors
    evaluation   coverage and errors along simulated docking runs
    node         the zenoh node (rovshield node perception)
"""
