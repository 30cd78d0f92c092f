# The default scenario with EuRoC's stereo pair (cam0 and cam1, 11 cm baseline).
extends: default
name: stereo
description: >-
  The default 30 s hand-held sweep seen by two cameras (EuRoC cam0/cam1 intrinsics and extrinsics).
cameras:
  - {name: cam0, preset: euroc_cam0, rate_hz: 20.0}
  - {name: cam1, preset: euroc_cam1, rate_hz: 20.0}
