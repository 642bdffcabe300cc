"""HMM speaker identification with open-set rejection (002 sec. 4.3).

Each enrolled speaker is a GMM-HMM (hmmlearn ``GMMHMM``, diagonal covariances) trained on the MFCC
features (:mod:`agents.acoustic.speaker.features`) of five acquisitions, as in the paper. A background
model (one-state GMM-HMM, the "UBM") is trained on all enrolled speakers pooled.

The known/unknown decision on an utterance with features ``X (T, D)`` uses the models of the
calibration folds (below), not the full models: with ``F`` folds, system ``f`` is every speaker's
fold-``f`` model and the fold-``f`` background (:func:`fold_systems`), and:

* each frame's share of the log-likelihood of every speaker model and of the background,
  ``l_k(t) = log p(x_t | x_<t, lambda_k)`` (:func:`frame_logliks`, the forward algorithm);
* open-set score ``s_k``: the mean over frames of ``l_k(t) - l_ubm(t)`` (nats per frame, the
  log-likelihood ratio per frame), averaged over the ``F`` systems (:func:`ensemble_scores`);
* ranking score ``r_k``: the same mean without the ``ModelConfig.trim_fraction`` lowest frames of
  that speaker (:func:`trimmed_mean`), with the FULL models and background (all the enrollment data:
  the closed-set choice needs no calibration, and they rank better under an interfering talker,
  :func:`identify_features`): frames where an interfering talker masks the voice say nothing about
  who is speaking, and a few of them decided the plain mean (:func:`speaker_scores`);
* best speaker ``k* = argmax_k r_k`` (closed set); the voice is ``unknown`` when ``s_k*`` is below the
  threshold at the utterance's SNR estimate (open set, :func:`threshold_at`): the frames that fit ``k*``
  worst are the evidence against it and stay in that score. (Trimming the open-set score too let an
  unenrolled voice through in tests/robot/test_voice.py.)

The threshold is calibrated on the enrollment data alone (:func:`calibrate`) by cross-validation
over acquisitions: fold ``a`` holds out acquisition ``a`` of EVERY speaker, whole. Every speaker model
is retrained without it (:func:`fold_models`, once per speaker at enrollment, stored) and so is the
background (:func:`calibrate`, per fold: a background that has seen the held-out audio scores it too
well and makes the genuine llr pessimistic). Each half of the held-out acquisition (about one sentence,
2-3 s like a test utterance) is a trial: genuine against its speaker's fold model and the fold
background, for the clean copy and each noisy copy (the conditions the models are trained for);
impostor against the OTHER speakers' fold models and the same fold background.
No model of a trial has heard its acquisition, which was recorded at its own talker position and
distance: a test utterance comes from elsewhere too. (Folds over half-acquisitions, until session 6:
the other half of the same recording, same position and room response, was in the fold model, and
10 instead of 5 fold models per speaker took twice the enrollment time.)
Enrollment prompts are usually the same sentences for everybody (they are in the benchmark), and the
fold holds out the same sentence of every speaker, so no model of a trial has heard its text: the
trials are text-independent like a real test utterance. (Scoring impostors with the other speakers'
full models, which have heard that sentence, raised the best impostor score by 1.4-2.2 nats/frame on
average and put the threshold far too high: 17 % of enrolled voices rejected at 10 dB and 46 % at
0 dB, bench_speaker.py --held-out.) With few enrolled speakers the impostor trials fall back to the
other speakers' full models (``ModelConfig.text_independent_min_speakers``): two or three clearly
different enrolled voices stand in badly for the unknown ones, and the higher threshold of the
text-dependent trials is the safer error there.

Why identification scores with the fold systems: the threshold must describe the scores it is applied
to. A full model has one acquisition more than a fold model and, with 96 Gaussians on about 2000
speech frames, fits unseen speech better: on the test voices of bench_speaker.py it scored 1-2
nats/frame higher than the fold models, genuine and unknown voices alike, by an amount that varies
with the draw and that no held-out trial can measure. Until session 7 the full models were
thresholded; the calibration then needed a compensating bias (impostor trials against a background
trained without the impostor, which raises their llr by about 2 nats/frame, while an unknown voice,
heard by no background, scores like an impostor the background has heard) and the two did not cancel
on every draw (held-out seed 4: 89 % of the unknown voices rejected at 10 dB).

Threshold: the equal-error point of the trials of each copy (:func:`choose_threshold`; a quarter of
the gap above the best impostor when the two classes do not overlap), at the copy's median SNR
estimate (:func:`agents.acoustic.speaker.features.snr_estimate_db`), interpolated at the SNR estimate
of the utterance (:func:`threshold_at`): genuine and impostor scores both rise with the noise (every
model has the noisy copies; an impostor's frames drown in the noise all models share), so one
threshold for all copies is too high for a clean utterance and too low for a noisy one. Below
``text_independent_min_speakers`` speakers, one threshold over all copies (see :func:`calibrate`).
With a single enrolled speaker there is no background; the score is then ``s_k*`` itself and the
threshold comes from the genuine trials only (weaker rejection).

Enrollment copies each utterance with white noise at ``augment_snr_db`` (multi-condition training)
so that models trained on clean acquisitions still match noisier ones (the 5 dB copy is what keeps
the closed-set accuracy at 0 dB SNR with an interfering talker; the 0 dB copy took the held-out voice
set of bench_speaker.py from 97.9 to 99.0 % at 0 dB SNR without one).

Modules: :mod:`~agents.acoustic.speaker.features` (MFCC features), :mod:`~agents.acoustic.speaker.models`
(the GMM-HMMs: training, frame log-likelihoods, enrollment features), :mod:`~agents.acoustic.speaker.decision`
(open-set scores, thresholds and their calibration), :mod:`~agents.acoustic.speaker.listener` (a beam toward
a track and the talker's label over a sliding window), :mod:`~agents.acoustic.speaker.database` (the enrolled
speakers on disk, ``SpeakerDB``). The names of the first four are the package's API (``speaker.calibrate``).
"""

from __future__ import annotations

from agents.acoustic.speaker.decision import (UNKNOWN, Calibration, Identification, calibrate, choose_threshold,
                                              copy_thresholds, decide, eer, ensemble_scores, fold_models,
                                              fold_split, fold_systems, identify_features, n_folds,
                                              open_set_scores, speaker_scores, threshold_at)
from agents.acoustic.speaker.listener import ListenResult, SpeakerStream, TrackListener
from agents.acoustic.speaker.models import (FRAMES_PER_GAUSSIAN, ModelConfig, Utterance, background_model,
                                            enrollment_features, frame_loglik, frame_logliks, speaker_model,
                                            train_hmm, trimmed_mean)

__all__ = [
    "UNKNOWN", "Calibration", "Identification", "calibrate", "choose_threshold", "copy_thresholds", "decide", "eer",
    "ensemble_scores", "fold_models", "fold_split", "fold_systems", "identify_features", "n_folds",
    "open_set_scores", "speaker_scores", "threshold_at",
    "ListenResult", "SpeakerStream", "TrackListener",
    "FRAMES_PER_GAUSSIAN", "ModelConfig", "Utterance", "background_model", "enrollment_features", "frame_loglik",
    "frame_logliks", "speaker_model", "train_hmm", "trimmed_mean",
]
