"""tagvio.frontend: tag detection and the visual frontend (the matching thread).

- :mod:`tagvio.frontend.tags`: :class:`TagDetector` (AprilTag 3 via pyapriltags, conventions'
  pixels and corner order).
- :mod:`tagvio.frontend.visual`: :class:`VisualFrontend` (tracking, outlier rejection, keyframes,
  new map points) producing immutable :class:`FrontendResult` messages.
- Building blocks: ``features`` (grid corners, masks, ORB), ``tracker`` (KLT), ``patches``
  (refinement of tracks against their reference patches), ``image_checks`` (bad frames),
  ``epipolar`` (essential/PnP RANSAC, epipolar-guided matching), ``matcher`` (projection
  matching), ``keyframes`` (policy), ``stereo`` (stereo matching and triangulation).

Submodules import OpenCV; import them directly (``from tagvio.frontend.tags import TagDetector``).
"""
