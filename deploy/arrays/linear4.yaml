# A linear array of 4 capsules 5 cm apart along the sensor x axis (a generic 4-mic bar: set
# spacing_m, or positions_m, to your own array's). A linear array cannot tell the
# two sides of its axis apart: its fixes are bearings in the half-plane y >= 0 of the sensor frame
# ("front") with attrs front_back_ambiguous: true and mirror_bearing_rad (localize.py).
array_id: linear4
n_mics: 4
layout: linear
spacing_m: 0.05
sample_rate_hz: 16000
height_m: 1.0
