"""Settings models of the acoustic agent's processing (localization, beams toward tracks), kept apart
from the numerical modules so that reading a config does not import them (the agent joins the bus and
says "starting" before it loads scipy). Re-exported by agents/acoustic/localization/localize.py and
beamforming/track_audio.py."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class LocalizerConfig(BaseModel):
    """Localization settings (002 4.1). Defaults: the paper's best speech settings."""

    model_config = ConfigDict(extra="forbid")

    method: Literal["geometric", "nn"] = Field("geometric", description="position estimator")
    nn_model: str | None = Field(None, description="model file (.npz) for method 'nn'")
    rho: float = Field(1.0, ge=0.0, le=1.0, description="MCSP exponent (002 Eq. 5); the paper found 0.5 best with 8 pairs, 1 (PHAT) is best with all pairs in reverberant simulations")
    frame_len: int = Field(1024, ge=64, le=16384, description="frame length (samples)")
    hop: int | None = Field(None, ge=16, le=16384, description="frame hop (samples); default frame_len")
    band_low_hz: float = Field(150.0, ge=0.0, description="GCC band lower edge (Hz)")
    band_high_hz: float = Field(7500.0, gt=0.0, description="GCC band upper edge (Hz)")
    frame_strategy: Literal["first", "max_energy", "average", "every"] = Field(
        "average", description="002 4.1: first detected frame / max-energy frame / average / every frame"
    )
    average_spectrum: bool = Field(True, description="'average': weight the frame-averaged cross-spectrum")
    window_s: float = Field(0.5, gt=0.0, le=10.0, description="max duration of one localization window (s)")
    pair_config: int = Field(0, ge=0, le=8, description="002 Table 1 configuration 1-8, or 0 = all 120 "
                             "pairs of the 16 (default: 8 pairs leave ~2.5 deg of reverberation bias)")
    steered_search: bool = Field(True, description="pick each pair's peak near the lags of the best "
                                 "steered hypothesis (sum of the 8 GCCs) instead of its global maximum")
    pick_halfwidth_samples: float = Field(1.0, gt=0.0, description="search half-width around the steered lag")
    hint_max_age_s: float = Field(0.6, ge=0.0, description="a fix younger than this selects the next 16 mics "
                                  "directly (0 = always search all around)")
    reselect_by_bearing: bool = Field(True, description="re-centre the 16 mics on the first bearing")
    mic_selection: Literal["auto", "facing_half", "informative", "all"] = Field(
        "auto", description="which pairs localize (selection.py): 'facing_half' = the paper's 16 facing mics "
        "of a ring; 'informative' = every pair whose delay moves with the hypothesised bearing; 'all' = every "
        "pair; 'auto' = all below 8 mics, facing_half for the paper's kind of ring, else informative")
    informative_min_fraction: float = Field(0.3, gt=0.0, le=1.0, description="'informative': keep pairs "
                                            "whose bearing sensitivity is at least this share of the best pair's")
    covariance: Literal["auto", "residual", "coherence"] = Field(
        "auto", description="published covariance: 'residual' = the fit residual over the TDOA floor (the "
        "paper's ring, calibrated on the simulator); 'coherence' = each pair's delay variance from its "
        "cross-spectrum (phase scatter over the peak's sharpness) inflated by the fit residual, pairs counted "
        "as independent delays, plus the sampling and aperture floor (covariance.py); 'auto' = residual "
        "with facing_half, else coherence")
    max_second_peak_ratio: float = Field(0.5, gt=0.0, le=1.01, description="arrays other than the paper's "
                                         "ring: no fix when the steered response has a second direction (outside "
                                         "the main lobe) this strong relative to the best, above its median "
                                         "(localize.second_peak); > 1 = never")
    residual_prior_dof: float = Field(20.0, ge=0.0, le=1e6, description="'coherence': weight (in delays) of "
                                      "the cross-spectrum variances against the fit residual (covariance."
                                      "residual_inflation)")
    coherence_sigma_scale: float = Field(1.0, gt=0.0, le=100.0, description="'coherence': multiplies the "
                                         "per-pair delay std from the cross-spectrum")
    incoherence_sigma_samples: float = Field(0.15, ge=0.0, le=10.0, description="'coherence': per-pair delay "
                                             "std added per unit of the pair's incoherence (1 - peak) / peak of its "
                                             "normalised GCC peak (samples): the reverberant field's bias")
    coherence_corr_hz: float = Field(500.0, ge=0.0, le=4000.0, description="'coherence': frequency span over "
                                     "which the phase errors of neighbouring bins are taken as correlated (Hz; "
                                     "reverberation's phase ripple): the Newey-West bandwidth of the delay variance")
    threshold_db: float = Field(5.0, gt=0.0, description="activity threshold above the noise floor (dB)")
    min_peak: float = Field(0.15, ge=0.0, le=1.0, description="reject pairs' mean GCC peak below this")
    tdoa_sigma_floor_samples: float = Field(0.05, gt=0.0, description="TDOA std floor per pair (samples); the fit residual sets the std above it")
    delay_scale_std: float = Field(0.1, ge=0.0, le=0.5, description="prior std of a common delay scale "
                                   "(unknown elevation, reverberation pull); 0 = none")
    max_tdoa_sigma_samples: float = Field(0.6, gt=0.0, description="drop fixes whose pair delays disagree "
                                          "more than this (rms residual, samples): reverberant tails")
    variance_inflation: float = Field(1.0, gt=0.0, le=100.0, description="multiplies the Fisher covariance "
                                      "(calibration against simulator truth)")
    bearing_floor_deg: float = Field(0.05, ge=0.0, le=30.0, description="bearing std added in quadrature: "
                                     "reverberation bias common to all pairs, invisible in the residuals, and "
                                     "microphone placement errors of a real array (raise it per installation). "
                                     "0.05 is calibrated on the simulator, whose floor and ceiling echoes of moving "
                                     "talkers are exact (live-path NEES, tests/acoustic/test_live_path_nees.py)")
    max_rel_range_std: float = Field(0.15, gt=0.0, description="publish 'position' if sigma_r/r below")
    range_min_m: float = Field(0.5, gt=0.0, description="lower bound on source range (m)")
    range_max_m: float = Field(15.0, gt=0.0, description="upper bound on source range (m)")
    source_height_m: float = Field(1.5, ge=0.0, le=5.0, description="assumed emitter height, speech (m)")
    rate_max_age_s: float = Field(1.0, ge=0.0, description="a fix younger than this gives the bearing rate "
                                  "for the motion term of the next one (timing.py)")
    range_rate_prior_mps: float = Field(1.0, ge=0.0, description="range rate assumed without a recent ranged "
                                        "fix (m/s, a walker), for the motion term of a window's range")
    max_range_rate_mps: float = Field(2.5, gt=0.0, description="cap on the measured range rate (m/s)")
    bearing_rate_prior_dps: float = Field(10.0, ge=0.0, description="bearing rate assumed without a recent fix "
                                          "(deg/s): a walker at 1.3 m/s, 4-7 m away")
    max_block_gap_s: float = Field(0.005, gt=0.0, description="a block whose capture time is off the "
                                   "buffered stream's end by more than this restarts framing (s)")
    stamp_sigma_s: float = Field(0.015, ge=0.0, le=1.0, description="std of the stamp against the emission "
                                 "time: propagation r/c (3-15 ms in a room) and onset picking (s)")
    motion_spread_factor: float = Field(1.0, ge=0.0, le=3.0, description="bearing std from motion = factor "
                                        "x rate x time spread of the window (1: the bearings mixed in the window)")
    max_bearing_rate_dps: float = Field(90.0, gt=0.0, description="cap on the measured bearing rate (deg/s)")
    impulsive_height_m: float = Field(0.1, ge=0.0, le=5.0, description="assumed height of impulsive sounds, "
                                      "footsteps (m): the shoe's contact with the floor")
    impulsive_max_frames: int = Field(0, ge=0, description="class 'impulsive' (height impulsive_height_m): "
                                      "segments of at most this many active frames whose power-weighted time "
                                      "spread is below impulsive_max_spread_s; 0 = off (every sound is 'voiced')")
    impulsive_max_spread_s: float = Field(0.02, gt=0.0, description="time spread of an impulsive window (s)")
    voiced_min_frames: int = Field(5, ge=1, description="class 'voiced' (height source_height_m) needs a segment "
                                   "of at least this many active frames; shorter non-impulsive ones are 'unknown'")
    range_cue: Literal["none", "echo"] = Field("none", description="range beyond the (unobservable) wavefront "
                                               "curvature: 'echo' = floor/ceiling image sources at the known "
                                               "bearing (range_cues.py, Ribeiro et al. 2010); needs "
                                               "ceiling_height_m and a known class (voiced / impulsive)")
    ceiling_height_m: float | None = Field(None, gt=0.5, le=20.0, description="floor-to-ceiling height of the "
                                           "array's room (m), for range_cue 'echo'")
    echo_sigma_samples: float = Field(0.25, gt=0.0, description="std of the echo lag (samples), calibrated on "
                                      "simulated rooms; sigma_r = sigma / |dT/dr| (range_cues.py Eq. 1)")
    source_height_std_m: float = Field(0.06, ge=0.0, description="std of the voiced emitter height (m; adults' "
                                       "mouth heights differ by about this much), "
                                       "propagated into the echo range std")
    impulsive_height_std_m: float = Field(0.03, ge=0.0, description="std of the impulsive emitter height (m)")
    echo_min_prominence: float = Field(4.0, gt=0.0, description="echo peak over the robust spread of the "
                                       "echo score; below: no range (bearing)")
    echo_max_second_ratio: float = Field(0.7, gt=0.0, le=1.0, description="a second echo peak farther than 0.3 m "
                                         "this close to the best makes the range ambiguous (bearing)")
    echo_range_floor_m: float = Field(0.01, ge=0.0, description="echo range std added in quadrature (m): what "
                                      "the image model does not know - in the simulator its own approximations "
                                      "(1 cm); on a real site raise it to the precision of the measured ceiling and "
                                      "array heights, the speed of sound (temperature) and the floor's evenness")
    echo_height_search_sigmas: float = Field(2.5, ge=0.0, le=5.0, description="scan the emitter height over "
                                             "+- this many height stds (range_cues.height_scan); 0 = assume it")
    echo_range_max_m: float = Field(6.0, gt=0.5, description="largest horizontal range searched by the echo cue (m)")



class TrackAudioConfig(BaseModel):
    """Beamforming toward fused tracks and speaker identification on the beams."""

    model_config = ConfigDict(extra="forbid")
    window_s: float = Field(3.0, gt=0.2, le=30.0, description="identification window (s)")
    hop_s: float = Field(1.0, gt=0.05, le=30.0, description="identification period (s)")
    max_tracks: int = Field(4, ge=1, le=32, description="beams at most (most recent tracks first)")
    track_timeout_s: float = Field(5.0, gt=0.0, description="drop a track not updated for this long (s)")
    max_predict_s: float = Field(2.0, ge=0.0, description="longest constant-velocity prediction (s)")
    label_max_age_s: float = Field(10.0, gt=0.0, description="a speaker decision older than this is "
                                   "not attached to measurements (s)")
    gate_chi2_1d: float = Field(6.63, gt=0.0, description="bearing gate (chi-square 1 dof, 99 %)")
    gate_chi2_2d: float = Field(9.21, gt=0.0, description="position gate (chi-square 2 dof, 99 %)")
    score_scale_npf: float = Field(0.5, gt=0.0, description="logistic scale of speaker_score "
                                   "(nats/frame)")
    pcm_full_scale: float = Field(1.0, gt=0.0, description="sample value mapped to int16 32767 "
                                  "(sim audio is in Pa: 1 Pa = 94 dB SPL)")
    activity_threshold_db: float = Field(5.0, gt=0.0, description="activity threshold above the "
                                         "noise floor (dB); blocks without activity train the noise "
                                         "covariance")
    activity_frame_len: int = Field(1024, ge=64, le=16384, description="activity frame (samples)")
    silent_steer_s: float = Field(0.5, ge=0.0, le=10.0, description="while the target is silent, "
                                  "re-steer the beam at most this often (s); 0 = every block")
    steer_tolerance_m: float = Field(0.001, ge=0.0, le=0.05, description="keep a beam's weights while "
                                     "the noise covariance is unchanged and the track moved so little that no "
                                     "microphone's path-length difference changed by more than this (m; 1 mm = "
                                     "0.07 rad at 4 kHz); 0 = recompute at every steer")
    noise_refresh_s: float = Field(1.0, ge=0.0, le=10.0, description="new target-silent frames reach a "
                                   "beam's MVDR weights at most this often (s; the noise covariance forgets "
                                   "over 6.4 s); 0 = at the first steer after them")
    noise_frame_stride: int = Field(2, ge=1, le=8, description="the noise covariance takes every k-th "
                                    "target-silent STFT frame (frames overlap by 75 %; 2 halves its cost)")
    source_height_m: float | None = Field(None, ge=0.0, le=5.0, description="talker mouth height "
                                          "(m) for 3-D steering; None = array plane")
    wav_dir: str | None = Field(None, description="save each track's beamformed stream as "
                                "WAV_DIR/<agent>_track<id>.wav (None = off)")
