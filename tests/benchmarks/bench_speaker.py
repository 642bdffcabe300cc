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
rejection of enrolled voices at the database's calibrated threshold, and the equal error rate of the
top score. Real-time factor: CPU time of beamforming + identification per second of audio, one core.

    OMP_NUM_THREADS=1 python tests/benchmarks/bench_speaker.py [--quick]

Floors (issue 6): >= 98 % closed-set accuracy at 0 dB on the MVDR output; MVDR clearly better than a
single microphone at 0 dB with an interferer; unknown rejected >= 90 % with <= 5 % enrolled rejected.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import numpy as np

from agents.acoustic import mvdr as B
from agents.acoustic import speaker as spk
from agents.acoustic.speaker_db import SpeakerDB
from tests.speaker import _scenes as S

FS = S.FS_HZ
RT60_S = 0.4
LEAD_S = 1.0
ENROLLED = S.VOICES[:8]
UNKNOWN = S.VOICES[8:] + S.UNKNOWN_EXTRA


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


def enroll(db: SpeakerDB, scene: Scene, rng) -> float:
    t = time.time()
    for v in ENROLLED:
        sigs = []
        for i in range(5):
            p = int(rng.integers(len(scene.pos)))
            x, nf = scene.capture(S.utterance(v, [2 * i, 2 * i + 1]), p, 20.0, rng)
            sigs.append((scene.mvdr(x, p, nf), FS))
        db.enroll(v.name, sigs, sources=[f"{v.name}_acq{i}" for i in range(5)])
    return time.time() - t


def trial(db, scene, voice, text_id, snr_db, interf, rng):
    """One test utterance: returns {front-end: Identification} and CPU seconds of the MVDR path."""
    speech = S.utterance(voice, [text_id], 3.0)[: 3 * FS]
    p, p_i = (int(v) for v in rng.choice(len(scene.pos), 2, replace=False))
    itf = S.utterance(UNKNOWN[int(rng.integers(len(UNKNOWN)))], [16, 17, 18], 4.5) if interf else None
    x, nf = scene.capture(speech, p, snr_db, rng, itf, p_i)
    t = time.process_time()
    y = scene.mvdr(x, p, nf)
    r_mvdr = db.identify(y, FS)
    cpu = time.process_time() - t
    r_mic = db.identify(x[0, int(LEAD_S * FS):], FS)
    return {"mic": r_mic, "mvdr": r_mvdr}, cpu, speech.size / FS


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 test utterances per voice and condition, fewer unknowns")
    ap.add_argument("--db", default=None, help="reuse/keep the enrolled database in this directory")
    ap.add_argument("--recalibrate", action="store_true", help="recompute the threshold of a reused --db")
    args = ap.parse_args(argv)
    n_test = 3 if args.quick else 6
    texts = list(range(10, 20))
    rng = np.random.default_rng(11)
    scene = Scene(12)
    root = Path(args.db) if args.db else Path(tempfile.mkdtemp(prefix="dps-bench-speakers-"))
    db = SpeakerDB(root)
    if not (db.exists() and db.load(require_speakers=False).names() == sorted(v.name for v in ENROLLED)):
        db.destroy()
        db = SpeakerDB(root)
        dt = enroll(db, scene, rng)
        print(f"enrolled {len(ENROLLED)} voices x 5 acquisitions (MVDR, 20 dB) in {dt:.0f} s -> {root}")
    elif args.recalibrate:
        db.recalibrate()
    db = SpeakerDB(root).load()
    cal = db.meta["calibration"]
    print(f"threshold {db.threshold:.3f} nats/frame (calibration EER {cal.get('eer')}, {len(cal['genuine'])} genuine, "
          f"{len(cal['impostor'])} impostor enrollment trials)")

    print(f"\nclosed-set accuracy, {len(ENROLLED)} voices x {n_test} test utterances of 3 s, RT60 {RT60_S} s")
    print(f"{'SNR dB':>6} {'interferer':>10} {'mic0 acc':>9} {'MVDR acc':>9} {'mic0 FR':>8} {'MVDR FR':>8}")
    results = {}
    cpu_s = audio_s = 0.0
    for interf in (False, True):
        for snr in (10.0, 5.0, 0.0):
            acc = {"mic": [], "mvdr": []}
            fr = {"mic": [], "mvdr": []}
            for v in ENROLLED:
                for k in rng.choice(texts, n_test, replace=False):
                    res, c, a = trial(db, scene, v, int(k), snr, interf, rng)
                    cpu_s += c
                    audio_s += a
                    for fe, r in res.items():
                        acc[fe].append(r.best == v.name)
                        fr[fe].append(r.name == spk.UNKNOWN)
            results[(snr, interf)] = {fe: (np.mean(acc[fe]), np.mean(fr[fe])) for fe in acc}
            rr = results[(snr, interf)]
            print(f"{snr:6.0f} {('talker' if interf else 'none'):>10} {100 * rr['mic'][0]:8.1f}% {100 * rr['mvdr'][0]:8.1f}% "
                  f"{100 * rr['mic'][1]:7.1f}% {100 * rr['mvdr'][1]:7.1f}%", flush=True)

    print(f"\nopen set: {len(UNKNOWN)} unenrolled voices vs {len(ENROLLED)} enrolled, MVDR output, no interferer")
    print(f"{'SNR dB':>6} {'unknown rejected':>17} {'enrolled rejected':>18} {'EER':>6}")
    unknowns = UNKNOWN if not args.quick else UNKNOWN[:8]
    open_rows = {}
    for snr in (10.0, 5.0, 0.0):
        gen, imp = [], []
        for v in ENROLLED:
            for k in rng.choice(texts, n_test, replace=False):
                res, c, a = trial(db, scene, v, int(k), snr, False, rng)
                gen.append(res["mvdr"].score if res["mvdr"].best == v.name else -np.inf)
        for v in unknowns:
            for k in rng.choice(texts, n_test, replace=False):
                res, c, a = trial(db, scene, v, int(k), snr, False, rng)
                imp.append(res["mvdr"].score)
        gen, imp = np.array(gen), np.array(imp)
        rej = float(np.mean(imp < db.threshold))
        frr = float(np.mean(gen < db.threshold))
        e, _ = spk.eer(np.where(np.isfinite(gen), gen, -1e9), imp)
        open_rows[snr] = (rej, frr, e)
        print(f"{snr:6.0f} {100 * rej:16.1f}% {100 * frr:17.1f}% {100 * e:5.1f}%", flush=True)
        if snr == 10.0:
            roc = (gen, imp)
    gen, imp = roc
    pts = "  ".join(f"{t:.2f}: {100 * np.mean(imp < t):.0f}%/{100 * np.mean(gen < t):.0f}%"
                    for t in sorted({*np.round(db.threshold + np.arange(-0.5, 1.6, 0.5), 2)}))
    print(f"operating points at 10 dB, threshold: unknown rejected / enrolled rejected\n  {pts}")

    rtf = cpu_s / audio_s
    print(f"\nreal-time factor (MVDR + identification, CPU s per audio s, one core): {rtf:.3f}")
    checks = [
        ("closed-set >= 98 % at 0 dB on MVDR (no interferer)", results[(0.0, False)]["mvdr"][0] >= 0.98),
        ("closed-set >= 98 % at 0 dB on MVDR (with interferer)", results[(0.0, True)]["mvdr"][0] >= 0.98),
        ("MVDR better than mic 0 at 0 dB with interferer (>= 10 points)",
         results[(0.0, True)]["mvdr"][0] >= results[(0.0, True)]["mic"][0] + 0.10),
        ("unknown rejected >= 90 % (10 dB)", open_rows[10.0][0] >= 0.90),
        ("enrolled rejected <= 5 % (10 dB)", open_rows[10.0][1] <= 0.05),
        ("real time on one core (RTF < 1)", rtf < 1.0),
    ]
    for name, ok in checks:
        print(f"{'PASS' if ok else 'FAIL'}  {name}")
    return 0 if all(ok for _, ok in checks) else 1


if __name__ == "__main__":
    raise SystemExit(main())
