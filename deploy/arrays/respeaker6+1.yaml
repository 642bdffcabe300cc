# Seeed ReSpeaker Mic Array (USB, 6+1): 6 capsules on a circle of radius 46.3 mm plus one at the
# centre (7 microphones). Radius from the ODAS configuration of the ReSpeaker 6-mic circular array
# ("Circular shape, R = 0.0463m", introlab/odas config respeaker_6_mic_array.cfg). Here mic 0..5
# go CCW on the circle from the sensor x axis, mic 6 is the centre capsule; map the channels of your
# firmware with channel_map.
array_id: respeaker6p1
n_mics: 7
layout: circular
diameter_m: 0.0926
center_mic: true
sample_rate_hz: 16000
height_m: 1.0
