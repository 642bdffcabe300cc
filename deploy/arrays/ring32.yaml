# The paper's array (002 section 4.1, Fig. 6): 32 microphones equally spaced on a 30 cm circle,
# mic k at 2*pi*k/32 CCW from the sensor x axis. Localization: the 16 facing microphones (selection.py).
array_id: ring32
n_mics: 32
layout: circular
diameter_m: 0.30
sample_rate_hz: 16000
height_m: 1.2
