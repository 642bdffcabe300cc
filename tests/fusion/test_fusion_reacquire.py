"""Track continuation: one track id per intruder across a detection gap, never one id for two people.

An omnidirectional camera (sector coverage of 2 pi, 20 m) at the site origin reports people at 4 frames/s
(Pd 0.9, 0.1 m noise, seeded), with their three principal colours. A gap in detections longer than
``delete_after_s`` (3 s) deletes the track; the next confirmation near it, reachable at
``reacquire_max_speed_mps`` x gap + ``reacquire_margin_m`` and with compatible colours, takes the lost id.
"""

import math
import random

import numpy as np
import pytest

from common.messages import Detection, Event, Measurement, Pose2D, Track
from fusion_server.fuser import Fuser
from fusion_server.maintenance import colour_distance
from fusion_server.replay import replay
from fusion_server.track_state import TrackMeta, accumulate
from fusion_server.tracker_config import TrackerConfig

FRAME_S = 0.25
SIGMA_M = 0.1
COVER = {"kind": "sector", "range_m": 20.0, "fov_rad": 2 * math.pi}
RED = [[170, 34, 34], [34, 50, 119], [191, 167, 37]]  # red shirt, blue trousers, yellow bag (shares sorted)
GREEN = [[30, 160, 40], [90, 90, 90], [240, 240, 240]]
T0 = 1000.0


def walk(start, velocity, t0=0.0):
    """Straight walk: position at scenario time t (s), m."""
    return lambda t: (start[0] + velocity[0] * (t - t0), start[1] + velocity[1] * (t - t0))


def camera(people, duration_s, seed=1, pd=0.9):
    """Measurements of the camera in time order. ``people``: list of (path(t) -> (x, y), visible(t) -> bool,
    colours); each frame reports the visible people detected (probability ``pd``), colour order swapped at
    random (as the agent's share order does)."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration_s / FRAME_S)):
        t = k * FRAME_S
        dets = []
        for path, visible, colours in people:
            if not visible(t) or rng.random() > pd:
                continue
            z = np.array(path(t)) + rng.normal(0.0, SIGMA_M, 2)
            cols = [list(c) for c in colours]
            if rng.random() < 0.3:
                cols[1], cols[2] = cols[2], cols[1]
            cols = [[int(np.clip(v + rng.normal(0, 4), 0, 255)) for v in c] for c in cols]
            dets.append(Detection("position", z, np.eye(2) * SIGMA_M**2, attrs={"colours": cols}))
        out.append(Measurement(agent="cam1", seq=k, t=T0 + t, sensor=Pose2D(0.0, 0.0, 0.0), detections=dets,
                               attrs={"coverage": COVER}))
    return out


def published(measurements, cfg):
    """The published stream of an offline replay in arrival order: (tracks, events)."""
    out = list(replay(measurements, cfg))
    return [m for m in out if isinstance(m, Track)], [m for m in out if isinstance(m, Event)]


def confirmed_ids(tracks):
    return sorted({tr.id for tr in tracks if tr.entity is None and tr.status in ("confirmed", "coasting")})


def live_confirmed_overlaps(tracks):
    """Replays the stream as a monitor would (latest message per id): the largest number of intruder tracks
    shown confirmed/coasting at once."""
    live: dict[int, str] = {}
    worst = 0
    for tr in tracks:
        if tr.entity is not None:
            continue
        if tr.status == "deleted":
            live.pop(tr.id, None)
        else:
            live[tr.id] = tr.status
        worst = max(worst, sum(s in ("confirmed", "coasting") for s in live.values()))
    return worst


def at(path, t):
    return np.array(path(t))


GAP = (5.0, 8.75)  # s: the person is not detected (passing close to the camera): longer than delete_after_s


def one_person(seed=1):
    path = walk((-5.0, 3.0), (1.3, 0.0))
    return path, camera([(path, lambda t: not GAP[0] <= t < GAP[1], RED)], 14.0, seed)


def test_gap_longer_than_deletion_keeps_one_id_with_continuation_and_two_without():
    path, ms = one_person()
    tracks0, _ = published(ms, TrackerConfig(reacquire_window_s=0.0))
    assert len(confirmed_ids(tracks0)) == 2  # the scenario really fragments without continuation

    cfg = TrackerConfig()
    tracks, events = published(ms, cfg)
    ids = confirmed_ids(tracks)
    assert len(ids) == 1
    (tid,) = ids
    kinds = [e.kind for e in events if e.track_id == tid]
    assert kinds.count("track_lost") == 1 and kinds.count("track_reacquired") == 1
    assert kinds.index("track_lost") < kinds.index("track_reacquired")
    re = next(e for e in events if e.kind == "track_reacquired")
    assert GAP[1] <= re.t - T0 <= GAP[1] + 1.0  # confirmed again within a second of reappearing (3 of 5 frames)
    # stream consistency: the id is published deleted, then confirmed again; the provisional id was published
    # (tentative) and is published deleted; never two live tracks for the person
    seq = [(tr.t, tr.status) for tr in tracks if tr.id == tid and tr.status in ("deleted", "confirmed")]
    i_del = next(i for i, (_, s) in enumerate(seq) if s == "deleted")
    assert any(s == "confirmed" for _, s in seq[i_del + 1:])
    provisional = {tr.id for tr in tracks if tr.entity is None and tr.id != tid}
    assert provisional  # the re-acquiring track was born under its own id
    for pid in provisional:
        msgs = [tr for tr in tracks if tr.id == pid]
        assert msgs[-1].status == "deleted"
        assert all(tr.status in ("tentative", "deleted") for tr in msgs)
    assert live_confirmed_overlaps(tracks) == 1
    # the continued track follows the person after the gap (0.1 m noise: 0.5 m tolerance)
    last = [tr for tr in tracks if tr.id == tid and tr.status == "confirmed"][-1]
    assert np.linalg.norm(last.x[:2] - at(path, last.t - T0)) < 0.5
    assert last.attrs["t_start"] < GAP[0] + T0  # the id's life is the first segment's


def test_late_arrivals_give_the_in_order_continuation_exactly():
    """Out-of-order arrival (40 % of frames 0-1 s late, inside the 3 s window): the same final tracker state,
    one confirmed id and a single track_reacquired event (re-runs repeat it, it is published once)."""
    _, ms = one_person(seed=2)
    f_in = Fuser(TrackerConfig())
    for m in ms:
        f_in.ingest(m)
    rnd = random.Random(5)
    arrival = sorted(ms, key=lambda m: m.t + (rnd.uniform(0.0, 1.0) if rnd.random() < 0.4 else 0.0))
    assert [m.seq for m in arrival] != [m.seq for m in ms]
    tracks, events = published(arrival, TrackerConfig())
    assert len(confirmed_ids(tracks)) == 1
    assert [e.kind for e in events].count("track_reacquired") == 1
    assert live_confirmed_overlaps(tracks) == 1
    f_late = Fuser(TrackerConfig())
    for m in arrival:
        f_late.ingest(m)
    a, b = f_in.window.state, f_late.window.state
    assert [(m.status, m.t_start, m.n_updates, m.sources) for m in a.meta] == \
        [(m.status, m.t_start, m.n_updates, m.sources) for m in b.meta]
    np.testing.assert_allclose(a.X, b.X, rtol=0, atol=1e-9)
    assert len(a.lost) == len(b.lost) == 0  # the lost record was consumed in both


def test_deterministic():
    _, ms = one_person(seed=3)
    a, ea = published(ms, TrackerConfig())
    b, eb = published(ms, TrackerConfig())
    assert [(t.id, t.t, t.status) for t in a] == [(t.id, t.t, t.status) for t in b]
    assert [(e.kind, e.track_id, e.t) for e in ea] == [(e.kind, e.track_id, e.t) for e in eb]


def test_two_people_walking_apart_keep_two_ids_and_the_one_lost_gets_its_own_back():
    a = walk((-1.0, 4.0), (-1.2, 0.3))
    b = walk((1.0, 4.0), (1.2, 0.3))
    ms = camera([(a, lambda t: not GAP[0] <= t < GAP[1], RED), (b, lambda t: True, RED)], 12.0, seed=4)
    tracks, events = published(ms, TrackerConfig())
    ids = confirmed_ids(tracks)
    assert len(ids) == 2
    assert [e.kind for e in events].count("track_reacquired") == 1
    # each id stays on its own person (nearest truth at each confirmed state, within 1 m)
    owner: dict[int, set] = {}
    for tr in tracks:
        if tr.status == "confirmed" and tr.entity is None:
            t = tr.t - T0
            da, db = np.linalg.norm(tr.x[:2] - at(a, t)), np.linalg.norm(tr.x[:2] - at(b, t))
            assert min(da, db) < 1.0
            owner.setdefault(tr.id, set()).add("a" if da < db else "b")
    assert sorted(map(sorted, owner.values())) == [["a"], ["b"]]


@pytest.mark.parametrize("case", ["far", "other_colours"])
def test_a_person_appearing_after_a_loss_is_not_the_lost_one_when_unreachable_or_other_colours(case):
    gone = 5.0  # A is last seen here ...
    a = walk((-5.0, 3.0), (1.3, 0.0))
    if case == "far":
        # ... B appears 4 s later 12.5 m away: reach 2 m/s x 4 s + 1 m = 9 m
        b, b_cols = walk((a(gone)[0] + 12.0, a(gone)[1] + 3.5), (0.0, -1.0), t0=9.0), RED
    else:
        # ... B appears 4 s later 1.5 m away (reachable) but dressed in green
        b, b_cols = walk((a(gone)[0] + 1.0, a(gone)[1] + 1.1), (0.0, 1.0), t0=9.0), GREEN
    ms = camera([(a, lambda t: t < gone, RED), (b, lambda t: t >= 9.0, b_cols)], 13.0, seed=6)
    tracks, events = published(ms, TrackerConfig())
    assert len(confirmed_ids(tracks)) == 2
    assert "track_reacquired" not in [e.kind for e in events]
    # same walk with B in A's colours and reachable: it is taken for A (the rule does fire here)
    if case == "other_colours":
        ms2 = camera([(a, lambda t: t < gone, RED), (b, lambda t: t >= 9.0, RED)], 13.0, seed=6)
        tracks2, events2 = published(ms2, TrackerConfig())
        assert len(confirmed_ids(tracks2)) == 1
        assert [e.kind for e in events2].count("track_reacquired") == 1


def test_continuation_window_is_respected():
    """A reappearance later than reacquire_window_s after the loss is a new track."""
    path = walk((-5.0, 3.0), (0.3, 0.0))  # slow: always reachable
    gap = (4.0, 4.0 + 3.0 + 2.5)  # deleted at ~7 s; reappears 2.5 s after the loss
    ms = camera([(path, lambda t: not gap[0] <= t < gap[1], RED)], 13.0, seed=7)
    assert len(confirmed_ids(published(ms, TrackerConfig(reacquire_window_s=5.0))[0])) == 1
    assert len(confirmed_ids(published(ms, TrackerConfig(reacquire_window_s=1.5))[0])) == 2


def test_colour_distance_ignores_slot_order_and_accumulate_aligns_swapped_colours():
    a = tuple(map(tuple, RED))
    swapped = (a[0], a[2], a[1])
    assert colour_distance(a, swapped) == pytest.approx(0.0, abs=1e-12)
    assert colour_distance(a, tuple(map(tuple, GREEN))) > 100.0
    m = TrackMeta(1, "tentative", None, 0.0, 0.0)
    for k in range(10):
        accumulate(m, {"colours": RED if k % 2 else [RED[0], RED[2], RED[1]]})
    assert colour_distance(m.colours, a) < 1e-9  # slot-wise means of swapped colours would be ~90 away
    # slots follow the first observation (yellow second here), each slot one colour, not a blue-yellow blend
    assert m.colours[1] == pytest.approx(a[2]) and m.colours[2] == pytest.approx(a[1])


def test_a_late_earlier_fix_that_moves_the_birth_keeps_the_id_already_published():
    """The camera starts and confirms a track; then an acoustic position fix captured before the camera's
    first frame arrives 1 s late. The re-run starts the track from that fix (another birth, another provisional
    id), and it is confirmed under the id the guard already saw: one confirmed id, never two live."""
    path = walk((-5.0, 3.0), (1.3, 0.0), t0=2.0)
    ms = [m for m in camera([(path, lambda t: t >= 2.0, RED)], 6.0, seed=8) if m.detections]
    fix_t = ms[0].t - 0.1
    fix = Measurement(agent="array1", seq=0, t=fix_t, sensor=Pose2D(10.0, 10.0, 0.0),
                      detections=[Detection("position", np.array(path(fix_t - T0)), np.eye(2) * 0.3**2)],
                      attrs={"coverage": {"kind": "audible"}})
    arrival = sorted(ms + [fix], key=lambda m: m.t + (1.0 if m is fix else 0.0))
    assert arrival.index(fix) > 3  # after the camera's confirmation (3 of its frames)
    tracks, events = published(arrival, TrackerConfig())
    assert len(confirmed_ids(tracks)) == 1
    assert live_confirmed_overlaps(tracks) == 1
    f_in = Fuser(TrackerConfig())
    for m in sorted(ms + [fix], key=lambda m: m.t):
        f_in.ingest(m)
    f_late = Fuser(TrackerConfig())
    for m in arrival:
        f_late.ingest(m)
    np.testing.assert_allclose(f_in.window.state.X, f_late.window.state.X, rtol=0, atol=1e-9)
    assert f_in.window.state.meta[0].sources == f_late.window.state.meta[0].sources == {"cam1", "array1"}


def test_a_person_turning_round_keeps_her_id_and_the_old_heading_is_not_left_on_the_map():
    """Walks east at 1.3 m/s, turns round (150 degrees) where the camera misses her for two frames, walks back:
    the motion model cannot follow (a new track starts on her) while the old one coasts on eastwards. The new
    track continues the old id at its confirmation, and the old state leaves the map then, not 3 s later."""
    t_turn, gap = 3.87, (3.87, 4.14)  # she turns as the camera loses her (measured in two_crossing)
    demo = {"motion": "imm", "q_m2ps3": 1.0}  # the demo's tracker
    out, back = (1.3, 0.0), (-1.3 * math.cos(math.radians(30)), 1.3 * math.sin(math.radians(30)))

    def path(t):
        x0, y0 = -4.0 + out[0] * min(t, t_turn), 2.0
        dt = max(0.0, t - t_turn)
        return (x0 + back[0] * dt, y0 + back[1] * dt)

    rng = np.random.default_rng(3)  # the demo's camera: 15 frames/s, 3 cm
    ms = []
    for k in range(int(9.0 * 15)):
        t = k / 15
        dets = [] if gap[0] <= t < gap[1] else [
            Detection("position", np.array(path(t)) + rng.normal(0.0, 0.03, 2), np.eye(2) * 0.03**2,
                      attrs={"colours": RED})]
        ms.append(Measurement(agent="cam1", seq=k, t=T0 + t, sensor=Pose2D(0.0, 0.0, 0.0), detections=dets,
                              attrs={"coverage": COVER}))
    tracks0, _ = published(ms, TrackerConfig(reacquire_window_s=0.0, **demo))
    assert len(confirmed_ids(tracks0)) == 2  # without continuation: a second id
    assert live_confirmed_overlaps(tracks0) == 2  # ... and the old one shown beside it, coasting away
    tracks, events = published(ms, TrackerConfig(**demo))
    (tid,) = confirmed_ids(tracks)
    re = [e for e in events if e.track_id == tid and e.kind == "track_reacquired"]
    assert len(re) == 1 and re[0].t - T0 <= gap[1] + 0.5  # picked up within 0.5 s of being seen again
    assert live_confirmed_overlaps(tracks) == 1
    after = [tr for tr in tracks if tr.id == tid and tr.status == "confirmed" and tr.t >= re[0].t]
    assert max(np.linalg.norm(tr.x[:2] - at(path, tr.t - T0)) for tr in after) < 0.3  # on her, not eastwards
    last = after[-1]
    assert np.linalg.norm(last.x[:2] - at(path, last.t - T0)) < 0.5
