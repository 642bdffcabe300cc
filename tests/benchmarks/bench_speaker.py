"""Speaker identification benchmark (002 sec. 4.3) on the array in a reverberant room.

Setup: 6 x 5 x 3 m ShoeBox room (pyroomacoustics image sources, RT60 0.4 s), 32-mic circular array of
30 cm diameter at the centre, talkers at 1.0-2.2 m from it. Eight espeak-ng voices are enrolled from
five acquisitions each (two sentences, ~5 s), captured by the array at 20 dB per-mic SNR and
MVDR-beamformed toward the talker, like the acoustic agent would. Test utterances are 3 s of other
sentences at other positions, preceded by 1 s where the target is silent (noise and interferer only):
MVDR takes its noise covariance from those frames.

Conditions: white sensor noise at 10 / 5 / 0 dB per-mic SNR (relative to the target's speech level at
mic 0), without / with an interfering talker (an unenrolled voice at another position, 0 dB SIR);
front-end: mic 0 alone vs the MVDR output steered at the true position. Open set: unenrolled voices
(never seen in enrollment) must come out ``unknown``; we report their rejection rate, the false
rejection of enrolled voices at the database's calibrated threshold (the one at each utterance's SNR
estimate), and the equal error rate of the top score minus that threshold. The threshold comes from the enrollment data only (cross-validation over acquisitions,
agents/acoustic/speaker/), never from these test trials.

Unenrolled voice set (rule in tests/speaker/_scenes.py): no unenrolled voice uses the espeak-ng
variant (formant set = synthetic vocal tract) of an enrolled voice; sybil ("en-029+f1", the f1 of
grace "en-gb-x-rp+f1") broke it and was replaced by tracy ("en-029+Alicia", same accent, pitch,
speed). The previous set (with sybil instead of tracy) and sybil alone are still measured and printed
("previous set", "same-variant") but the floors are checked on the current set. Voices that resemble
an enrolled one without sharing its variant (oscar/bob, peggy/erin) stay in the set.

Real-time factor: CPU time of beamforming + identification per second of audio, one core.

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_speaker.py [--quick] [--held-out --seed 1] [--n-test 12]
        [--audio-cache DIR] [--set FIELD=VALUE ...]

The run has two phases. Rendering (room, noise, MVDR) draws every random number: the enrollment
acquisitions, then each test trial in a fixed order; it does not depend on the speaker models. Scoring
enrolls a database from the rendered acquisitions and identifies every trial. --audio-cache DIR keeps
the rendered audio (about 0.5 GB per set and seed) so that a second run with other settings
(--set n_mix=16, --set false_reject_target=0.03: any ModelConfig or FeatureConfig field, for the new database)
skips the 20 minutes of rendering and gives the same trials. The real-time factor adds the MVDR CPU
time measured while rendering to the identification time measured while scoring.

--held-out: enrolls the other voices, with other positions and noise (--seed). The model and feature
settings were chosen on the default voices and draws, then on held-out seeds 1-3 (the calibration and
the ranking of session 7) and 1-4 (the fold-system scores and the SNR-dependent threshold of session
8). Session 10's median-smoothed pitch (chosen on seeds 2 and 6) and threshold at a target false-reject
rate (chosen on replayed scores of seeds 1, 2, 4, 6 and 7) were then checked on seeds 3 and 5, the
default set, and seed 8, which no choice had seen; seed 9 and up are unseen.

Floors (issue 6): >= 98 % closed-set accuracy at 0 dB on the MVDR output; MVDR clearly better than a
single microphone at 0 dB with an interferer; unknown rejected >= 90 % with <= 5 % enrolled rejected.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np

from agents.acoustic.beamforming import mvdr as B
from agents.acoustic import speaker as spk
from agents.acoustic.speaker.database import SpeakerDB
from agents.acoustic.speaker.features import FeatureConfig
from tests.speaker import _scenes as S

FS = S.FS_HZ
RT60_S = 0.4
LEAD_S = 1.0
ENROLLED = S.VOICES[:8]
UNKNOWN = S.VOICES[8:] + S.UNKNOWN_EXTRA
SAME_VARIANT = S.SAME_VARIANT_VOICES      # measured, not part of the current open set


def positions(n: int, rng) -> list[tuple[float, float]]:
    """Talker positions at 1.0-2.2 m from the array centre, inside the room with a 0.5 m margin."""
    out = []
    cx, cy = S.ARRAY_CENTER_M
    while len(out) < n:
        r, a = rng.uniform(1.0, 2.2), rng.uniform(-np.pi, np.pi)
        p = (round(cx + r * np.cos(a), 2), round(cy + r * np.sin(a), 2))
        if 0.5 < p[0] < S.ROOM_DIM_M[0] - 0.5 and 0.5 < p[1] < S.ROOM_DIM_M[1] - 0.5:
            out.append(p)
    return out


class Scene:
    """The room with a fixed set of talker positions (RIRs computed once, cached on disk)."""

    def __init__(self, n_pos: int, seed: int = 3):
        rng = np.random.default_rng(seed)
        self.mic = S.circular_array()
        self.pos = positions(n_pos, rng)
        self.h = S.rirs(self.mic, self.pos, RT60_S)

    def capture(self, speech, p, snr_db, rng, interferer=None, p_i=None):
        """Array signals ``(M, N)`` of ``speech`` at position index ``p`` after ``LEAD_S`` of silence.

        Sensor noise at ``snr_db`` below the target speech level at mic 0; interferer (if any)
        scaled to the same level, talking from the start. Returns (x, oracle noise-frame mask).
        """
        lead = int(LEAD_S * FS)
        s = np.concatenate([np.zeros(lead), speech])
        n = s.size
        x_t = S.convolve(self.h[p], s, n)
        level = S.active_power(x_t[0])
        x = x_t + S.sensor_noise(x_t.shape, level / 10 ** (snr_db / 10), rng)
        if interferer is not None:
            si = np.resize(interferer, n)
            x_i = S.convolve(self.h[p_i], si, n)
            x = x + x_i * np.sqrt(level / S.active_power(x_i[0]))
        T = B.stft(x[:1]).shape[2]
        centre_s = (np.arange(T) * B.DEFAULT_HOP - (B.DEFAULT_N_FFT - B.DEFAULT_HOP) + B.DEFAULT_N_FFT / 2) / FS
        return x, centre_s < LEAD_S - 0.05

    def mvdr(self, x, p, noise_frames):
        y = B.beamform_to_point(x, FS, self.mic, self.pos[p], "mvdr", noise_frames=noise_frames)
        return y[int(LEAD_S * FS):]


def render_enrollment(scene: Scene, rng) -> dict[str, list[tuple[np.ndarray, int]]]:
    """Five acquisitions per enrolled voice, MVDR output at 20 dB per-mic SNR: {name: [(x, fs)]}."""
    speakers = {}
    for v in ENROLLED:
        sigs = []
        for i in range(5):
            p = int(rng.integers(len(scene.pos)))
            x, nf = scene.capture(S.utterance(v, [2 * i, 2 * i + 1]), p, 20.0, rng)
            sigs.append((scene.mvdr(x, p, nf).astype(np.float32), FS))
        speakers[v.name] = sigs
    return speakers


def render_trial(scene, voice, text_id, snr_db, interf, rng) -> dict:
    """One test utterance: mic 0 and MVDR audio, with the CPU seconds of the MVDR path."""
    speech = S.utterance(voice, [text_id], 3.0)[: 3 * FS]
    p, p_i = (int(v) for v in rng.choice(len(scene.pos), 2, replace=False))
    itf = S.utterance(UNKNOWN[int(rng.integers(len(UNKNOWN)))], [16, 17, 18], 4.5) if interf else None
    x, nf = scene.capture(speech, p, snr_db, rng, itf, p_i)
    t = time.process_time()
    y = scene.mvdr(x, p, nf)
    cpu = time.process_time() - t
    return dict(voice=voice.name, text=int(text_id), snr=float(snr_db), interf=bool(interf),
                mvdr=y.astype(np.float32), mic=x[0, int(LEAD_S * FS):].astype(np.float32),
                mvdr_cpu_s=cpu, audio_s=speech.size / FS)


def render(args, n_test: int, unknowns: list) -> dict:
    """Every random draw of the benchmark, in a fixed order: enrollment, closed-set trials (interferer
    off/on x SNR 10/5/0 x enrolled voice x n_test), open-set trials (per SNR: enrolled voices, then the
    unknown and same-variant voices)."""
    texts = list(range(10, len(S.TEXTS)))    # never used for enrollment (sentences 0-9)
    rng = np.random.default_rng(11 + 1000 * args.seed)
    scene = Scene(12, seed=3 + 1000 * args.seed)
    t = time.time()
    out = {"enroll": render_enrollment(scene, rng), "closed": [], "open": []}
    print(f"rendered the enrollment of {len(ENROLLED)} voices x 5 acquisitions (MVDR, 20 dB) in {time.time() - t:.0f} s",
          flush=True)
    for interf in (False, True):
        for snr in (10.0, 5.0, 0.0):
            for v in ENROLLED:
                for k in rng.choice(texts, n_test, replace=False):
                    out["closed"].append(render_trial(scene, v, int(k), snr, interf, rng))
            print(f"rendered closed-set trials, {snr:.0f} dB, interferer {'on' if interf else 'off'} "
                  f"({time.time() - t:.0f} s)", flush=True)
    for snr in (10.0, 5.0, 0.0):
        for v in list(ENROLLED) + list(unknowns) + list(SAME_VARIANT):
            for k in rng.choice(texts, n_test, replace=False):
                out["open"].append(render_trial(scene, v, int(k), snr, False, rng))
        print(f"rendered open-set trials, {snr:.0f} dB ({time.time() - t:.0f} s)", flush=True)
    return out


def rendered(args, n_test: int, unknowns: list) -> dict:
    """:func:`render`, or its copy in ``--audio-cache`` (keyed by voice set, seed and trial count)."""
    if not args.audio_cache:
        return render(args, n_test, unknowns)
    key = f"{'held-out' if args.held_out else 'default'}_seed{args.seed}_n{n_test}{'_quick' if args.quick else ''}"
    path = Path(args.audio_cache) / f"bench_speaker_{key}.pkl"
    voices = {"enrolled": [(v.name, v.spec, v.pitch, v.speed_wpm) for v in ENROLLED],
              "unknown": [(v.name, v.spec, v.pitch, v.speed_wpm) for v in list(unknowns) + list(SAME_VARIANT)]}
    if path.exists():
        with open(path, "rb") as f:
            data = pickle.load(f)
        if data.get("voices") == voices:
            print(f"rendered audio from {path}")
            return data
        print(f"{path} was rendered for other voices: rendering again")
    data = render(args, n_test, unknowns)
    data["voices"] = voices
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as f:
        pickle.dump(data, f, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)
    print(f"rendered audio saved to {path}")
    return data


def settings(pairs: list[str]) -> tuple[spk.ModelConfig, FeatureConfig]:
    """``--set FIELD=VALUE`` (JSON values) onto the ModelConfig / FeatureConfig of a new database."""
    m, f = {}, {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        if not sep:
            raise SystemExit(f"--set {pair!r}: expected FIELD=VALUE")
        try:
            v = json.loads(value)
        except json.JSONDecodeError:
            v = value
        if name in spk.ModelConfig.model_fields:
            m[name] = v
        elif name in FeatureConfig.model_fields:
            f[name] = v
        else:
            raise SystemExit(f"--set {name}: not a field of ModelConfig or FeatureConfig")
    return spk.ModelConfig(**m), FeatureConfig(**f)


def identify(db, trial) -> tuple[dict, float]:
    """{front-end: Identification} of a rendered trial, and the CPU seconds of identifying its MVDR audio."""
    t = time.process_time()
    r_mvdr = db.identify(trial["mvdr"], FS)
    cpu = time.process_time() - t
    return {"mic": db.identify(trial["mic"], FS), "mvdr": r_mvdr}, cpu


def trial_scores(kind: str, trial: dict, res: dict) -> dict:
    """One trial of --scores-out: its draw and the per-speaker open-set scores of each front-end."""
    return {"set": kind, **{k: trial[k] for k in ("voice", "text", "snr", "interf")},
            **{fe: {n: round(v, 4) for n, v in r.scores.items()} for fe, r in res.items()},
            "threshold": {fe: round(r.threshold, 4) for fe, r in res.items()},
            "snr_db": {fe: None if r.snr_db is None else round(r.snr_db, 2) for fe, r in res.items()},
            "n_frames": res["mvdr"].n_frames}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 test utterances per voice and condition, fewer unknowns")
    ap.add_argument("--db", default=None, help="reuse/keep the enrolled database in this directory")
    ap.add_argument("--recalibrate", action="store_true", help="recompute the threshold of a reused --db")
    ap.add_argument("--held-out", action="store_true",
                    help="a check of the settings on data they were not chosen on: enroll the 8 voices that are "
                         "unenrolled by default (ivan .. peggy), the other 11 are the unknowns, other talker "
                         "positions, noise and sentence draws (--seed)")
    ap.add_argument("--seed", type=int, default=0, help="offset of the scene / trial random seeds")
    ap.add_argument("--n-test", type=int, default=12,
                    help="test utterances per voice and condition (12: 96 closed-set trials per condition, so "
                         "that the 98 %% floor allows one error; with 48 it would demand none)")
    ap.add_argument("--audio-cache", default=None,
                    help="keep the rendered audio in this directory and reuse it (same voices, seed, trial count)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="a ModelConfig or FeatureConfig setting of the new database (JSON value), repeatable")
    ap.add_argument("--render-only", action="store_true",
                    help="render the audio into --audio-cache and stop (to score variants on it later)")
    ap.add_argument("--scores-out", default=None, metavar="FILE.json",
                    help="write every trial's per-speaker scores and the database's calibration scores here "
                         "(to study threshold rules without enrolling again)")
    args = ap.parse_args(argv)
    if args.render_only and not args.audio_cache:
        raise SystemExit("--render-only needs --audio-cache DIR")
    global ENROLLED, UNKNOWN
    if args.held_out:
        everyone = S.VOICES + S.UNKNOWN_EXTRA
        ENROLLED, UNKNOWN = everyone[8:16], everyone[:8] + everyone[16:]
        print(f"held-out check: enrolled {', '.join(v.name for v in ENROLLED)}; seed {args.seed}")
    model_cfg, feature_cfg = settings(args.set)
    if args.set:
        print(f"settings of the new database: {', '.join(args.set)}")
    n_test = 3 if args.quick else args.n_test
    unknowns = UNKNOWN if not args.quick else UNKNOWN[:8]
    data = rendered(args, n_test, unknowns)
    if args.render_only:
        return 0
    root = Path(args.db) if args.db else Path(tempfile.mkdtemp(prefix="dps-bench-speakers-"))
    db = SpeakerDB(root)
    if not (db.exists() and db.load(require_speakers=False).names() == sorted(v.name for v in ENROLLED)):
        db.destroy()
        db = SpeakerDB(root, model_cfg=model_cfg, feature_cfg=feature_cfg)
        t = time.time()
        db.enroll_many({name: (sigs, [f"{name}_acq{i}" for i in range(len(sigs))])
                        for name, sigs in data["enroll"].items()})   # one background + calibration
        print(f"enrolled {len(ENROLLED)} voices x 5 acquisitions (MVDR, 20 dB) in {time.time() - t:.0f} s -> {root}")
    else:
        if args.set:
            print(f"--set ignored: {root} is an enrolled database and keeps its own settings")
        if args.recalibrate:
            db.recalibrate()
    db = SpeakerDB(root).load()
    cal = db.meta["calibration"]
    print(f"threshold {db.threshold:.3f} nats/frame over all copies (calibration EER {cal.get('eer')}, "
          f"{len(cal['genuine'])} genuine, {len(cal['impostor'])} impostor enrollment trials); by SNR estimate: "
          + ", ".join(f"{t:.2f} at {x:.1f} dB" for x, t in zip(cal.get("copy_snr_db", []), cal.get("copy_thresholds", []))))

    print(f"\nclosed-set accuracy, {len(ENROLLED)} voices x {n_test} test utterances of 3 s, RT60 {RT60_S} s")
    print(f"{'SNR dB':>6} {'interferer':>10} {'mic0 acc':>9} {'MVDR acc':>9} {'mic0 FR':>8} {'MVDR FR':>8}")
    results = {}
    dumped = []
    cpu_s = audio_s = 0.0
    closed = iter(data["closed"])
    for interf in (False, True):
        for snr in (10.0, 5.0, 0.0):
            acc = {"mic": [], "mvdr": []}
            fr = {"mic": [], "mvdr": []}
            for v in ENROLLED:
                for _ in range(n_test):
                    tr = next(closed)
                    assert (tr["voice"], tr["snr"], tr["interf"]) == (v.name, snr, interf), "rendered trials out of order"
                    res, c = identify(db, tr)
                    dumped.append(trial_scores("closed", tr, res))
                    cpu_s += c + tr["mvdr_cpu_s"]
                    audio_s += tr["audio_s"]
                    for fe, r in res.items():
                        acc[fe].append(r.best == v.name)
                        fr[fe].append(r.name == spk.UNKNOWN)
            results[(snr, interf)] = {fe: (np.mean(acc[fe]), np.mean(fr[fe])) for fe in acc}
            rr = results[(snr, interf)]
            print(f"{snr:6.0f} {('talker' if interf else 'none'):>10} {100 * rr['mic'][0]:8.1f}% {100 * rr['mvdr'][0]:8.1f}% "
                  f"{100 * rr['mic'][1]:7.1f}% {100 * rr['mvdr'][1]:7.1f}%", flush=True)

    previous = [v for v in unknowns if v.name != "tracy"] + list(SAME_VARIANT)   # the set before the rule
    print(f"\nopen set, MVDR output, no interferer: current set = {len(unknowns)} unenrolled voices "
          f"({', '.join(v.name for v in unknowns)}) vs {len(ENROLLED)} enrolled;\n  previous set (before the "
          f"same-variant rule) = {', '.join(v.name for v in previous)}; same-variant = "
          f"{', '.join(f'{v.name} ({v.spec})' for v in SAME_VARIANT)}")
    print(f"{'SNR dB':>6} {'set':>15} {'unknown rejected':>17} {'enrolled rejected':>18} {'EER':>6}")
    open_rows = {}
    enrolled_names = {v.name for v in ENROLLED}
    for snr in (10.0, 5.0, 0.0):
        # margin = open-set score minus the threshold the database chose for the trial (at its SNR estimate)
        gen, imp = [], {}
        for tr in (t for t in data["open"] if t["snr"] == snr):
            res = identify(db, tr)[0]
            dumped.append(trial_scores("open", tr, res))
            r = res["mvdr"]
            if tr["voice"] in enrolled_names:
                gen.append(r.score - r.threshold if r.best == tr["voice"] else -np.inf)
            else:
                imp.setdefault(tr["voice"], []).append(r.score - r.threshold)
        gen = np.array(gen)
        g_eer = np.where(np.isfinite(gen), gen, -1e9)
        frr = float(np.mean(gen < 0.0))
        for label, voices in (("current", unknowns), ("previous set", previous), ("same-variant", SAME_VARIANT)):
            i = np.concatenate([imp[v.name] for v in voices])
            rej = float(np.mean(i < 0.0))
            e, _ = spk.eer(g_eer, i)
            if label == "current":
                open_rows[snr] = (rej, frr, e)
                if snr == 10.0:
                    roc = (gen, i)
            print(f"{snr:6.0f} {label:>15} {100 * rej:16.1f}% {100 * frr:17.1f}% {100 * e:5.1f}%", flush=True)
    gen, imp = roc
    pts = "  ".join(f"{t:+.1f}: {100 * np.mean(imp < t):.0f}%/{100 * np.mean(gen < t):.0f}%"
                    for t in np.arange(-1.0, 1.6, 0.5))
    print(f"operating points at 10 dB (current set), threshold offset (nats/frame): unknown rejected / enrolled "
          f"rejected\n  {pts}")

    if args.scores_out:
        Path(args.scores_out).write_text(json.dumps({
            "threshold": db.threshold, "calibration": cal, "enrolled": sorted(enrolled_names),
            "model": db.meta["model"], "features": db.meta["features"], "trials": dumped}))
        print(f"trial scores written to {args.scores_out}")
    # both sets of enrolled trials at 10 dB without interferer (the same condition, separate draws)
    enrolled_fr_10 = 0.5 * (open_rows[10.0][1] + results[(10.0, False)]["mvdr"][1])
    print(f"\nenrolled rejected at 10 dB, open-set and closed-set trials ({2 * len(ENROLLED) * n_test}): "
          f"{100 * enrolled_fr_10:.1f}%")
    rtf = cpu_s / audio_s
    print(f"\nreal-time factor (MVDR + identification, CPU s per audio s, one core): {rtf:.3f}")
    checks = [
        ("closed-set >= 98 % at 0 dB on MVDR (no interferer)", results[(0.0, False)]["mvdr"][0] >= 0.98),
        ("closed-set >= 98 % at 0 dB on MVDR (with interferer)", results[(0.0, True)]["mvdr"][0] >= 0.98),
        ("MVDR better than mic 0 at 0 dB with interferer (>= 10 points)",
         results[(0.0, True)]["mvdr"][0] >= results[(0.0, True)]["mic"][0] + 0.10),
        ("unknown rejected >= 90 % (10 dB, current set)", open_rows[10.0][0] >= 0.90),
        ("enrolled rejected <= 5 % (10 dB)", open_rows[10.0][1] <= 0.05),
        ("enrolled rejected <= 5 % (10 dB, the open-set and the closed-set trials without interferer)",
         enrolled_fr_10 <= 0.05),
        ("real time on one core (RTF < 1)", rtf < 1.0),
    ]
    for name, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
