"""Static omnidirectional vision agent (002 section 3).

Modules by role: ``background`` (historical background, 002 Eq. 1-2), ``blobs`` (connected
components, foot pixel, three principal colours), ``ghosts`` (ghost removal), ``omnicam`` (the
unified projection camera model), ``calibration`` (fit it to floor correspondences), ``detect``
(frame -> floor detections with covariances), ``interface`` (the frame-source and source-plugin
protocols), ``sources`` (video / live frames; the simulator's camera is a plugin), ``main`` (the agent
process), ``cli`` (``dps vision detect|calibrate|run``).
"""
