"""Calibration (``tagvio calibrate``): camera intrinsics, camera-camera and camera-IMU extrinsics
and the camera-IMU time offset from one recording of a target (a Kalibr AprilGrid or a tag map).

Layers: beside :mod:`tagvio.pipeline` (it reads recordings as ``tagvio run`` does and solves with
:mod:`tagvio.estimator`'s full batch), below :mod:`tagvio.cli`. The library never prints.
"""
