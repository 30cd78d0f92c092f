"""tagvio.mapping: the map point store shared by the frontend and the estimator.

- :mod:`tagvio.mapping.map`: :class:`Map` (thread-safe, one lock owner, immutable snapshots).
- :mod:`tagvio.mapping.mappoint`: :class:`MapPoint`, :class:`Observation`, states and removal reasons.
- :mod:`tagvio.mapping.new_points`: triangulation of candidate tracks with acceptance checks.
- :mod:`tagvio.mapping.ply`: ``map.ply`` writer and reader.
"""
