"""TrackListener: streaming MVDR toward a track + speaker label on the beamformed stream."""

import numpy as np

from agents.acoustic.beamforming import mvdr as B
from agents.acoustic.speaker import TrackListener
from agents.acoustic.speaker.database import SpeakerDB
from tests.speaker import _scenes as S
from tests.speaker.conftest import ENROLLED, FS


def test_listener_labels_target_through_interferer(enrolled_db):
    db = SpeakerDB(enrolled_db).load()
    mic = S.circular_array(16, 0.15)
    tgt, itf = (4.4, 3.4), (1.6, 1.4)
    h_t, h_i = S.rirs(mic, [tgt, itf], None)    # anechoic: the database was enrolled on dry speech
    lead = FS
    speech = S.utterance(ENROLLED[2], [16], 3.5)[: int(3.5 * FS)]
    s_t = np.concatenate([np.zeros(lead), speech])
    n = s_t.size
    s_i = np.resize(S.utterance(S.VOICES[9], [17, 18], 5.0), n)
    x_t, x_i = S.convolve(h_t, s_t, n), S.convolve(h_i, s_i, n)
    x_i *= np.sqrt(S.active_power(x_t[0]) / S.active_power(x_i[0]))
    rng = np.random.default_rng(2)
    x = x_t + x_i + S.sensor_noise(x_t.shape, S.active_power(x_t[0]) * 1e-2, rng)
    lis = TrackListener(mic, FS, identify=db.identify, window_s=3.0, hop_s=1.0)
    pcm, labels = [], []
    blk = 1600
    for i in range(0, n, blk):
        r = lis.process(x[:, i:i + blk], tgt, target_silent=i + blk <= lead)
        pcm.append(r.pcm)
        if r.identification is not None:
            labels.append(r.identification)
    y = np.concatenate(pcm)
    # stream lag: n_fft - hop samples of overlap plus less than one hop of unframed input are pending
    assert lis.beam.n_fft - lis.beam.hop <= n - y.size < lis.beam.n_fft
    assert labels and all(lb.best == ENROLLED[2].name for lb in labels), [(lb.best, lb.score) for lb in labels]
    assert labels[-1].name == ENROLLED[2].name, (labels[-1].score, labels[-1].threshold)
    # the same (final) weights in batch give the interferer suppression the stream achieved
    w = lis.beam.w
    y_t, y_i = B.beamform(x_t, FS, w), B.beamform(x_i, FS, w)
    sir_in = 10 * np.log10(S.power(x_t[0][lead:]) / S.power(x_i[0][lead:]))
    sir_out = 10 * np.log10(S.power(y_t[lead:]) / S.power(y_i[lead:]))
    assert sir_out - sir_in > 8.0
