# miniDSP UMA-8 USB microphone array: 7 MEMS capsules, 6 on a circle of radius ~43 mm and one at the
# centre, 8 USB channels. Geometry: miniDSP's UMA-8 user manual (6 + 1 layout); the radius as measured
# on the board by users (42.3-42.6 mm for the ring capsules, e.g. the UMA-8 coordinate files of
# birdsong-localisation projects on GitHub). (The issue's "7 on a ring + centre" would be 8 capsules;
# the real board has 6 + 1.) Channel 0 is the centre capsule, 1-6 the ring; channel 7 unused.
array_id: minidsp_uma8
n_mics: 7
layout: circular
diameter_m: 0.086
center_mic: true
n_channels: 8
channel_map: [1, 2, 3, 4, 5, 6, 0]
sample_rate_hz: 16000
height_m: 1.0
