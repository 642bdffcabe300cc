"""A simulated scenario end to end: ``dps sim`` + the vision agent + the fusion server -> tracks on the page.

Processes: router, monitor, ``dps fusion run``, ``dps sim --scenario one_intruder --agents vision`` (truth
publisher + the static vision agent of ``agents/vision`` rendering its omnidirectional camera). The page's
track positions are compared with the scenario's own ground truth (``agents.sim.world.World``) at each
track's time.
"""

from __future__ import annotations

import json
import math
import subprocess
import time

import pytest

from tests.conftest import ROOT, spawn, stop
from tests.monitor.conftest import SITE, artifact, start_fusion

SITE_PLAN = ROOT / "agents" / "sim" / "scenarios" / "one_intruder.yaml"


@pytest.fixture(scope="module")
def scenario(mod_router, monitor, tmp_path_factory):
    wd = tmp_path_factory.mktemp("scenario")
    fusion = start_fusion(mod_router, wd)
    t0 = time.time() + 2.0
    sim = spawn(["-m", "common.cli", "sim", "--scenario", "one_intruder", "--site", SITE, "--connect", mod_router,
                 "--agents", "vision", "--workdir", str(wd / "sim"), "--t0", repr(t0), "--seed", "0"],
                stdout=open(wd / "sim.out", "w"), stderr=subprocess.STDOUT)
    yield t0
    stop(sim)
    stop(fusion)


def test_tracks_of_a_simulated_intruder_appear_and_follow_the_truth(page, scenario):
    from agents.sim.world import World

    t0 = scenario
    world = World("one_intruder", 0)
    page.wait_for_function("Object.values(window.dps.view.tracks).some(t => !t.entity && t.status === 'confirmed')",
                           timeout=45000)
    samples = []  # (track id, t, x, y) of confirmed person tracks as the page holds them
    for _ in range(16):
        for t in page.evaluate("Object.values(window.dps.view.tracks)"):
            if t["entity"] is None and t["status"] == "confirmed" and (not samples or samples[-1][1] != t["t"]):
                samples.append((t["id"], t["t"], t["x_m"], t["y_m"]))
        time.sleep(0.5)
    assert len(samples) >= 8
    # the page's main track (most samples; a flickering-clutter track may exist too) is where the simulated
    # person was at that track's time
    main_id = max({i for i, *_ in samples}, key=lambda i: sum(s[0] == i for s in samples))
    mine = [s for s in samples if s[0] == main_id]
    errs = []
    for _, t, x, y in mine:
        person = [o for o in world.truth_at(t - t0).objects if o.kind == "person"][0]
        errs.append(math.dist((x, y), (person.x_m, person.y_m)))
    errs.sort()
    print(f"track {main_id}: {len(errs)} samples, error to truth median {errs[len(errs) // 2]:.3f} m, "
          f"max {errs[-1]:.3f} m")
    assert len(mine) >= 6
    # (the tracker may overshoot a sharp turn for a moment: that is the fusion's accuracy, scored elsewhere)
    assert errs[len(errs) // 2] < 0.3 and sum(e < 0.5 for e in errs) >= 0.8 * len(errs), errs
    # and it moves as the person does (1.3 m/s with one 3 s stop; on a busy machine the first confirmed track
    # may come late, when the person already stands at the end of the walk): the track's path over the samples
    # against the truth's path at the same times
    path = sum(math.dist(a[2:], b[2:]) for a, b in zip(mine, mine[1:]))
    tp = [next(o for o in world.truth_at(t - t0).objects if o.kind == "person") for _, t, _, _ in mine]
    truth_path = sum(math.dist((a.x_m, a.y_m), (b.x_m, b.y_m)) for a, b in zip(tp, tp[1:]))
    print(f"track path {path:.2f} m, truth path {truth_path:.2f} m over {mine[-1][1] - mine[0][1]:.1f} s")
    if truth_path > 1.5:
        assert path > 0.6 * truth_path, (path, truth_path, mine)
    # no wild jumps either: between two samples the track never moves more than 1 m beyond what the person moved
    # (the track's own errors, bounded above, may add up over a whole path on a busy machine: a step is the test)
    excess = [math.dist(a[2:], b[2:]) - math.dist((pa.x_m, pa.y_m), (pb.x_m, pb.y_m))
              for a, b, pa, pb in zip(mine, mine[1:], tp, tp[1:])]
    assert max(excess, default=0.0) < 1.0, (excess, mine)
    drawn = page.get_attribute("#map", "data-tracks")
    assert any(s == "confirmed" for _, _, _, s in json.loads(drawn))
    page.wait_for_function("document.querySelector(\"figure[data-key='cam1/thumbnail'] img\")?.naturalWidth > 0")
    page.screenshot(path=str(artifact("monitor_sim.png")))
