"""Speaker id on real read speech through simulated rooms (issue 21, item 4): DPS GMM-UBM alone and fused with
d-vectors vs the previous DPS HMMs vs a plain MFCC + GMM baseline.

Data: ``../shared/realdata/librispeech/`` (or ``--data DIR`` holding ``librispeech/``): 5 enrolled LibriSpeech
speakers (about 10 utterances of one chapter each) and 60 strangers (one utterance each, never enrolled).

* Enrollment: the first ``--n-enroll`` (5) utterances of each enrolled speaker, clean.
* Genuine trials: each remaining utterance, ``--draws`` times per condition, through a pyroomacoustics shoebox
  room (image source; RT60 the Sabine target of the condition; talker-microphone distance drawn in 1-4 m)
  plus white noise at the condition's SNR. Enrollment and test conditions differ (clean vs room).
* Stranger trials: each of the 60 strangers once per condition, same rooms and noise.
* The cohort of the GMM-UBM method must not contain a tested stranger: the benchmark does NOT use the shipped
  cohort (it is made from these 60 strangers). It builds two half cohorts with the same code
  (``agents.acoustic.speaker.cohort.build``): A from the strangers of even index, B from the odd ones; a
  database enrolled with cohort A is tested on the odd strangers and one with cohort B on the even ones
  (cross-fitting), and genuine trials are scored by both. The d-vector cohorts of the halves are built the same
  way (``agents.acoustic.speaker.dvector.build_cohort``, the same signals).

Systems: ``dps-ubm`` (``RoomSpeakerDB``, the default of ``dps speaker enroll``), ``dps-dvector`` (``RoomSpeakerDB``
with ``backend: dvector``, ``dps speaker enroll --method dvector``: the GMM-UBM score fused with the S-normalised
cosine of Resemblyzer d-vectors; its encoder was trained on LibriSpeech train-other-500 and VoxCeleb 1/2, disjoint
from the speakers here: test-other and train-clean-100), ``dps-hmm`` (``SpeakerDB``, the
previous DPS settings; slow, so only on the ``--hmm-conditions``), ``mfcc-gmm`` (scikit-learn
``GaussianMixture`` per speaker, 32 diagonal components on 20 MFCC + deltas of the energy-gated frames; open-set
score: the best speaker's log-likelihood per frame minus that of a GMM of all enrolled speakers pooled;
threshold at the equal-error point of leave-one-utterance-out clean trials).

Prints per condition and system: closed-set accuracy, enrolled rejected, strangers accepted, EER; the floors
(RT60 <= 0.6 s and SNR >= 10 dB: closed set >= 95 %, enrolled rejected <= 10 %, strangers accepted <= 5 %)
with ok/FAIL for dps-ubm and dps-dvector; and the enrollment time of 5 speakers on one core (floor 3 min) of each
(and of the HMMs').

The room draws are seeded by ``--seed`` (default 21, the reported run) and the condition. The settings of the
GMM-UBM method (Z-norm, 8 enrollment copies, the threshold at the balance of ``false_reject_target`` 0.10 and
``false_accept_target`` 0.05 on the calibration trials) were chosen on the draws of seeds 1 and 2
(agents/acoustic/speaker/room_db.py), not on 21; so was the choice of S-norm for the d-vector score (Z-norm
alone and raw cosines separated worse); its fusion weight 0.5 was not tuned.

Run: ``OMP_NUM_THREADS=1 .venv/bin/python tests/benchmarks/bench_real_speech.py [--quick] [--seed N]``
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")          # one core (the enrollment floor is on one core)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import soundfile as sf  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from agents.acoustic.speaker import cohort as cohort_mod  # noqa: E402
from agents.acoustic.speaker.augment import room_copy  # noqa: E402
from agents.acoustic.speaker.decision import UNKNOWN, eer  # noqa: E402
from agents.acoustic.speaker.features import FeatureConfig, deltas, mfcc, speech_frames  # noqa: E402
from agents.acoustic.speaker.vad import TOO_LITTLE_SPEECH  # noqa: E402

CONDITIONS = [(0.3, 20.0), (0.3, 10.0), (0.6, 20.0), (0.6, 10.0), (0.8, 5.0), (0.8, 0.0), (0.45, 15.0)]
FLOOR_CLOSED, FLOOR_REJECTED, FLOOR_ACCEPTED, FLOOR_ENROLL_S = 0.95, 0.10, 0.05, 180.0
REJECT = (UNKNOWN, TOO_LITTLE_SPEECH)


def in_floor(rt60_s: float, snr_db: float) -> bool:
    return rt60_s <= 0.6 and snr_db >= 10.0


def read(path: Path) -> np.ndarray:
    x, fs = sf.read(str(path), dtype="float64", always_2d=True)
    assert fs == 16000, f"{path}: {fs} Hz"
    return x.mean(axis=1)


class MfccGmm:
    """The plain baseline: one GaussianMixture per speaker on MFCC + deltas, llr against a pooled GMM."""

    def __init__(self, enroll: dict[str, list[np.ndarray]], n_components: int = 32):
        from sklearn.mixture import GaussianMixture
        self.cfg = FeatureConfig()
        self.names = sorted(enroll)
        feats = {n: [self.features(x) for x in xs] for n, xs in enroll.items()}

        def gmm(X):
            g = GaussianMixture(n_components, covariance_type="diag", reg_covar=1e-3, random_state=0, max_iter=100)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                return g.fit(X)
        self.models = {n: gmm(np.vstack(feats[n])) for n in self.names}
        self.bg = gmm(np.vstack([X for n in self.names for X in feats[n]]))
        # threshold: equal-error point of leave-one-utterance-out clean trials (genuine: held-out utterance vs
        # its speaker's model without it; impostor: vs the other speakers' full models)
        g, imp = [], []
        for n in self.names:
            for i, X in enumerate(feats[n]):
                m = gmm(np.vstack([Y for j, Y in enumerate(feats[n]) if j != i]))
                b = self.bg.score(X)
                g.append(m.score(X) - b)
                imp.append(max(self.models[o].score(X) - b for o in self.names if o != n))
        self.threshold = eer(np.array(g), np.array(imp))[1]

    def features(self, x: np.ndarray) -> np.ndarray:
        C, e = mfcc(x, self.cfg)
        X = np.hstack([C, deltas(C, 2)])[speech_frames(e)]
        return X

    def identify(self, x: np.ndarray) -> tuple[str, str, float]:
        X = self.features(x)
        if X.shape[0] < 10:
            return TOO_LITTLE_SPEECH, "", float("nan")
        b = self.bg.score(X)
        s = {n: self.models[n].score(X) - b for n in self.names}
        best = max(s, key=s.get)
        return (best if s[best] >= self.threshold else UNKNOWN), best, s[best]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(ROOT.parent / "shared" / "realdata"), help="folder holding librispeech/")
    ap.add_argument("--n-enroll", type=int, default=5)
    ap.add_argument("--draws", type=int, default=2, help="room draws per genuine test utterance and condition")
    ap.add_argument("--hmm-conditions", default="0.3/20,0.6/10",
                    help="conditions (RT60/SNR) on which the previous DPS HMMs are run ('' = none; they are slow)")
    ap.add_argument("--systems", default="dps-ubm,dps-dvector,dps-hmm,mfcc-gmm", help="comma-separated subset to run")
    ap.add_argument("--conditions", default="", help="RT60/SNR list, e.g. 0.3/20,0.6/10 (default: all)")
    ap.add_argument("--quick", action="store_true", help="three conditions, one draw")
    ap.add_argument("--seed", type=int, default=21, help="seed of the test rooms, distances and noise (with the "
                    "condition); 21 is the reported run, others check that a result is not one draw's")
    a = ap.parse_args(argv)
    lib = Path(a.data) / "librispeech"
    enrolled_dirs = sorted(p for p in (lib / "enrolled").iterdir() if p.is_dir())
    strangers = sorted((lib / "strangers").glob("*.flac"))
    if len(enrolled_dirs) < 2 or len(strangers) < 4:
        print(f"{lib}: need enrolled/<speaker>/ folders and strangers/*.flac", file=sys.stderr)
        return 2
    conditions = CONDITIONS[:4] if a.quick else CONDITIONS
    if a.conditions:
        conditions = [tuple(float(v) for v in c.split("/")) for c in a.conditions.split(",")]
    systems = set(a.systems.split(","))
    draws = 1 if a.quick else a.draws
    hmm_conds = {tuple(float(v) for v in c.split("/")) for c in a.hmm_conditions.split(",") if c}
    enroll = {f"s{d.name}": [read(f) for f in sorted(d.glob("*.flac"))[: a.n_enroll]] for d in enrolled_dirs}
    tests = {f"s{d.name}": [read(f) for f in sorted(d.glob("*.flac"))[a.n_enroll:]] for d in enrolled_dirs}
    strange = [read(f) for f in strangers]
    print(f"data: {lib}: {len(enroll)} enrolled speakers ({a.n_enroll} clean utterances each to enroll, "
          f"{sum(map(len, tests.values()))} to test x {draws} room draws), {len(strange)} strangers")

    # --- the GMM-UBM method (alone, and fused with d-vectors), cross-fitted cohorts
    from agents.acoustic.speaker.room_db import RoomSpeakerDB, UBMSpeakerConfig
    tmp = Path(tempfile.mkdtemp(prefix="bench_real_speech_"))
    halves = {"A": [i for i in range(len(strange)) if i % 2 == 0], "B": [i for i in range(len(strange)) if i % 2 == 1]}
    room_systems = {k: v for k, v in (("dps-ubm", UBMSpeakerConfig()),
                                      ("dps-dvector", UBMSpeakerConfig.for_backend("dvector"))) if k in systems}
    dbs, t_cohort, t_enroll, cpu_enroll = {k: {} for k in room_systems}, {}, {}, {}
    for h, idx in (halves.items() if room_systems else ()):
        t0 = time.perf_counter()
        voices = {strangers[i].stem: [(strange[i], 16000)] for i in idx}
        c = cohort_mod.build(voices, seed=0)
        c.save(tmp / f"cohort_{h}.npz")
        if "dps-dvector" in room_systems:
            from agents.acoustic.speaker import dvector
            dv = dvector.build_cohort(voices, seed=0)
            dv.check_aligned(c)
            dv.save(tmp / f"dvectors_{h}.npz")
        t_cohort[h] = time.perf_counter() - t0
        for sysname, cfg in room_systems.items():
            t0, c0 = time.perf_counter(), time.process_time()
            db = RoomSpeakerDB(tmp / f"db_{sysname}_{h}", cohort=tmp / f"cohort_{h}.npz", cfg=cfg,
                               dvector_cohort=tmp / f"dvectors_{h}.npz" if cfg.backend == "dvector" else None)
            db.enroll_many({n: ([(x, 16000) for x in xs], None) for n, xs in enroll.items()})
            t_enroll[sysname, h], cpu_enroll[sysname, h] = time.perf_counter() - t0, time.process_time() - c0
            dbs[sysname][h] = db.load()
            cal = db.meta["calibration"]
            print(f"{sysname}, cohort {h}: {len(idx)} strangers, built in {t_cohort[h]:.1f} s; enrollment of "
                  f"{len(enroll)} speakers {t_enroll[sysname, h]:.1f} s ({cpu_enroll[sysname, h]:.1f} s CPU); "
                  f"threshold {db.threshold:.3f}, calibration EER {100 * cal['eer']:.1f} %")
    test_half = {i: ("B" if i % 2 == 0 else "A") for i in range(len(strange))}   # never the stranger's own half

    baselines = {}
    if "mfcc-gmm" in systems:
        t0 = time.perf_counter()
        baselines["mfcc-gmm"] = MfccGmm(enroll)
        print(f"mfcc-gmm: trained in {time.perf_counter() - t0:.1f} s, threshold {baselines['mfcc-gmm'].threshold:.3f}")
    if "dps-hmm" in systems:
        if hmm_conds:
            from agents.acoustic.speaker.database import SpeakerDB
            t0, c0 = time.perf_counter(), time.process_time()
            hdb = SpeakerDB(tmp / "db_hmm", workers=1)
            hdb.enroll_many({n: ([(x, 16000) for x in xs], None) for n, xs in enroll.items()})
            t_enroll["hmm"], cpu_enroll["hmm"] = time.perf_counter() - t0, time.process_time() - c0
            baselines["dps-hmm"] = hdb.load()
            print(f"dps-hmm (previous DPS settings): enrollment of {len(enroll)} speakers {t_enroll['hmm']:.1f} s "
                  f"({cpu_enroll['hmm']:.1f} s CPU, one process)")

    rows = []
    for ci, (rt60, snr) in enumerate(conditions):
        rng = np.random.default_rng([a.seed, round(100 * rt60), round(snr)])   # same draws in any run
        gen = [(n, room_copy(x, rt60, rng.uniform(1.0, 4.0), snr, rng)) for n, xs in tests.items() for x in xs
               for _ in range(draws)]
        imp = [(i, room_copy(x, rt60, rng.uniform(1.0, 4.0), snr, rng)) for i, x in enumerate(strange)]
        res = {}
        for sysname, sdbs in dbs.items():
            t0 = time.perf_counter()
            g_s, g_ok, g_rej, i_s, i_acc = [], 0, 0, [], 0
            for n, y in gen:
                for h in ("A", "B"):
                    r = sdbs[h].identify(y, 16000)
                    g_ok += r.best == n and r.status == "ok"
                    g_rej += r.name in REJECT
                    g_s.append(r.scores.get(n, -np.inf))
            for i, y in imp:
                r = sdbs[test_half[i]].identify(y, 16000)
                i_acc += r.name not in REJECT
                i_s.append(r.score if r.status == "ok" else -np.inf)
            res[sysname] = (g_ok / (2 * len(gen)), g_rej / (2 * len(gen)), i_acc / len(imp),
                            eer(np.array(g_s), np.array(i_s))[0], time.perf_counter() - t0)
        for bname, sys_ in baselines.items():
            if bname == "dps-hmm" and (rt60, snr) not in hmm_conds:
                continue
            t0 = time.perf_counter()
            g_s, g_ok, g_rej, i_s, i_acc = [], 0, 0, [], 0
            for n, y in gen:
                if bname == "dps-hmm":
                    try:
                        r = sys_.identify(y, 16000)
                        name, best, score, sc = r.name, r.best, r.score, r.scores.get(n, -np.inf)
                    except ValueError:          # the previous settings raised on too little speech
                        name, best, score, sc = TOO_LITTLE_SPEECH, "", -np.inf, -np.inf
                else:
                    name, best, score = sys_.identify(y)
                    sc = score if best == n else -np.inf
                g_ok += best == n
                g_rej += name in REJECT
                g_s.append(sc)
            for i, y in imp:
                if bname == "dps-hmm":
                    try:
                        r = sys_.identify(y, 16000)
                        name, score = r.name, r.score
                    except ValueError:
                        name, score = TOO_LITTLE_SPEECH, -np.inf
                else:
                    name, _, score = sys_.identify(y)
                i_acc += name not in REJECT
                i_s.append(score if np.isfinite(score) else -np.inf)
            res[bname] = (g_ok / len(gen), g_rej / len(gen), i_acc / len(imp),
                          eer(np.array(g_s), np.array(i_s))[0], time.perf_counter() - t0)
        for sysname, (acc, rej, accd, e, dt) in res.items():
            rows.append((rt60, snr, sysname, acc, rej, accd, e, dt, len(gen), len(imp)))
        print(f"  condition RT60 {rt60} s, {snr:g} dB done", file=sys.stderr, flush=True)

    print()
    print("Speaker id on LibriSpeech speakers through simulated rooms (genuine: 5 enrolled speakers' held-out "
          "utterances; unknown: 60 strangers)")
    print(f"{'RT60 s':>6s} {'SNR dB':>6s}  {'system':<11s} {'closed set':>8s} {'enrolled rej.':>13s} "
          f"{'strangers acc.':>14s} {'EER':>6s} {'trials g/s':>10s} {'s':>6s}  floors (dps-*, RT60<=0.6, SNR>=10)")
    sys_ok = {k: True for k in dbs}
    for rt60, snr, sysname, acc, rej, accd, e, dt, ng, ni in rows:
        verdict = ""
        if sysname in dbs and in_floor(rt60, snr):
            ok = acc >= FLOOR_CLOSED and rej <= FLOOR_REJECTED and accd <= FLOOR_ACCEPTED
            sys_ok[sysname] &= ok
            verdict = ("ok" if ok else "FAIL") + (f"  (>= {100 * FLOOR_CLOSED:g} %, <= {100 * FLOOR_REJECTED:g} %, "
                                                  f"<= {100 * FLOOR_ACCEPTED:g} %)")
        print(f"{rt60:6.2f} {snr:6.0f}  {sysname:<11s} {100 * acc:7.1f}% {100 * rej:12.1f}% {100 * accd:13.1f}% "
              f"{100 * e:5.1f}% {ng:>4d}/{ni:<5d} {dt:6.1f}  {verdict}")
    print()
    for k in ("hmm",):
        if k in t_enroll:
            print(f"enrollment of {len(enroll)} speakers, previous DPS HMMs: {t_enroll[k]:.1f} s wall, "
                  f"{cpu_enroll[k]:.1f} s CPU (one process)")
    for sysname in dbs:
        te = max(t_enroll[sysname, "A"], t_enroll[sysname, "B"])
        ce = max(cpu_enroll[sysname, "A"], cpu_enroll[sysname, "B"])
        ok = ce <= FLOOR_ENROLL_S
        sys_ok[sysname] &= ok
        print(f"enrollment of {len(enroll)} speakers, one process, one thread ({sysname}, with room copies and "
              f"calibration): {ce:.1f} s CPU ({te:.1f} s wall on this machine; floor {FLOOR_ENROLL_S:.0f} s) "
              f"{'ok' if ok else 'FAIL'}")
    for sysname, ok in sys_ok.items():
        print(f"all floors, {sysname}:", "ok" if ok else "FAIL")
    return 0 if all(sys_ok.values()) else 1


if __name__ == "__main__":
    raise SystemExit(main())
