# Seeed ReSpeaker USB Mic Array v2.0 (4 capsules; the 4-Mic Array for Raspberry Pi has the same
# square): capsules at +-32 mm on the x and y axes, i.e. a square of side 45.3 mm (the issue's
# "3 cm" is not the real geometry). Source: the ODAS configuration of this array
# (introlab/odas, config respeaker_usb_4_mic_array.cfg: mics at (-0.032, 0), (0, -0.032),
# (0.032, 0), (0, 0.032) m). With the 6-channel firmware, channels 1-4 carry the raw capsules
# (channel 0 is the processed ASR stream, 5 the playback).
array_id: respeaker4
n_mics: 4
layout: irregular
positions_m:
  - [-0.032, 0.0]
  - [0.0, -0.032]
  - [0.032, 0.0]
  - [0.0, 0.032]
n_channels: 6
channel_map: [1, 2, 3, 4]
sample_rate_hz: 16000
height_m: 1.0
