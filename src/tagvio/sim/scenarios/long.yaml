# The default scene for 10 minutes: drift, memory and run-time tests.
extends: default
name: long
description: The default hand-held sweep for 10 minutes (12,000 frames).
duration_s: 600.0
