# Static acoustic agent on a real array (dps acoustic run --config deploy/acoustic.yaml).
# `dps sim` writes the same file for its simulated arrays with source: {type: sim, ...}.
agent_id: array1
site_file: site.yaml                          # site, router, NTP servers (capture times are corrected before stamping)
source: {type: device, device: null}          # PortAudio default device (needs `pip install sounddevice`)
# source: {type: file, path: capture.wav, t0_unix: 1765540000.0}
array:                                        # geometry, channel map and pose in the site frame
  array_id: array1
  n_mics: 32
  diameter_m: 0.30
  sample_rate_hz: 16000
  x_m: 2.0
  y_m: 3.0
  height_m: 1.2                               # above the floor
  heading_rad: 0.0
localizer:
  method: geometric                           # or nn with nn_model: MODEL.npz (dps acoustic train)
  frame_strategy: average
  window_s: 0.5
  pair_config: 0                              # 0 = all pairs of the 16 facing microphones; 5 = 002 Table 1 conf. 5
  # Range from the floor and ceiling echoes (agents/acoustic/localization/range_cues.py). Without it a 30 cm array
  # publishes bearings only. Measure the room's floor-to-ceiling height where the array hangs.
  range_cue: echo
  ceiling_height_m: 2.8
  source_height_m: 1.6                        # a voice: mouth height (std source_height_std_m, 0.06 m)
  impulsive_height_m: 0.1                     # footsteps
  impulsive_max_frames: 4                     # short impulsive segments are footsteps
beamform: true                                # MVDR beams toward the fused tracks -> AudioChunks
speaker_db: null                              # a `dps speaker enroll` database directory to name talkers
