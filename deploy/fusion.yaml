# Sample config of the fusion server (dps fusion run --config THIS). Every field but agent_id has a default.
agent_id: fusion
site_file: site.yaml         # site, router, NTP servers, PKI: shared by every process
status_period_s: 1.0
publish_rate_hz: 10.0        # every live track, on the wall clock
publish_on_change: true      # and each changed track right after the measurement that changed it
max_future_s: 5.0            # refuse measurements stamped farther in the future than this
tracker:
  motion: cv                 # cv | imm (constant velocity + near-constant position, for walk-and-stop)
  q_m2ps3: 0.5               # continuous white-noise acceleration PSD per axis
  gate_probability: 0.99
  confirm_m: 3               # M-of-N confirmation
  confirm_n: 5
  coast_after_s: 1.0
  delete_after_s: 3.0
  window_s: 3.0              # out-of-sequence window: older measurements are counted too late
  bearing_initiation: true   # start tracks from two bearings of different sensors
