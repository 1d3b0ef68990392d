"""Live localization from a stream of read batches."""

import numpy as np
import pytest
import synthetic as S

from antspin.live import LiveLocator
from antspin.methods import get_method
from antspin.reads import Read, Reads, concat_reads


def batches(reads, batch_s=0.5):
    edges = np.arange(reads.t_s[0], reads.t_s[-1] + batch_s, batch_s)
    for lo in edges:
        yield reads.take((reads.t_s >= lo) & (reads.t_s < lo + batch_s)), lo + batch_s


@pytest.mark.parametrize("scene", [S.scene_2d(side_tags=True), S.scene_3d()], ids=["2d", "3d"])
def test_live_equals_offline_and_appears_as_the_beam_passes(scene):
    cap = S.capture(scene)
    offline = {t.epc: t for t in get_method("paper").locate(cap).tags}
    live = LiveLocator(scene)
    when = {}
    for batch, now in batches(cap.reads):
        for t in live.feed(batch, now_s=now):
            when[t.epc] = now
    final = live.finish()
    assert [t.epc for t in final.tags] == [t.epc for t in scene.targets]
    for t in final.tags:
        assert t.position_m == pytest.approx(offline[t.epc].position_m, abs=1e-9)
    if len(scene.spins) == 1:
        # most tags were located well before the end of the spin, not all at the end
        early = [e for e, w in when.items() if w < scene.spins[0].t_end_s - 10]
        assert len(early) >= len(scene.targets) // 2, when
    else:
        # 3-D: nothing before both spins have passed the tag and all four references
        assert min(when.values()) > scene.spins[1].t_start_s


def test_feed_single_reads_and_concat():
    scene = S.scene_2d()
    cap = S.capture(scene)
    r = cap.reads

    def read(i):
        return Read(float(r.t_s[i]), "A", r.epcs[r.epc[i]], float(r.rssi_dbm[i]))

    reads = [read(i) for i in range(200)]
    live = LiveLocator(scene)
    live.feed(reads[:100])
    live.feed(reads[100:])
    merged = live.reads()
    assert len(merged) == 200 and np.all(np.diff(merged.t_s) >= 0)
    # two slices of one table: the same 20 reads with the same codes; given out of time
    # order, the same reads sorted by time
    both = concat_reads([r.take(slice(0, 10)), r.take(slice(10, 20))])
    assert both.epcs == r.epcs and both.antenna_ids == r.antenna_ids
    assert np.array_equal(both.t_s, r.t_s[:20]) and np.array_equal(both.epc, r.epc[:20])
    assert np.array_equal(both.rssi_dbm, r.rssi_dbm[:20])
    swapped = concat_reads([r.take(slice(10, 20)), r.take(slice(0, 10))])
    assert np.all(np.diff(swapped.t_s) >= 0) and swapped.epcs == r.epcs
    assert sorted(zip(swapped.t_s, swapped.epc, swapped.rssi_dbm, strict=True)) == sorted(
        zip(r.t_s[:20], r.epc[:20], r.rssi_dbm[:20], strict=True))
    # batches with their own code tables (as a stream delivers them): one table of every
    # EPC, in order of first appearance, and each read keeps its own EPC
    half = len(r) // 2  # half a turn later the beam faces other tags
    later = [read(i) for i in range(half, half + 200)]
    a, b = Reads.from_reads(reads), Reads.from_reads(later)
    assert set(b.epcs) - set(a.epcs) and set(a.epcs) - set(b.epcs)  # the tables do differ
    joined = concat_reads([b, a])
    assert joined.epcs == tuple(dict.fromkeys([*b.epcs, *a.epcs]))
    got = sorted((t, joined.epcs[e], x)
                 for t, e, x in zip(joined.t_s, joined.epc, joined.rssi_dbm, strict=True))
    assert got == sorted((x.t_s, x.epc, x.rssi_dbm) for x in [*reads, *later])


def test_live_on_the_simulator_locates_during_the_spin():
    # the simulated reader keeps reading tags faintly all round (back lobe, reflections):
    # tags must still be located as the beam passes, not only when the spin ends
    from antspin.sim import load_scene, simulate, stream

    scene, params = load_scene("assets/scenes/paper-2d.json")
    live = LiveLocator(scene)
    when = {}
    for batch in stream(scene, params, seed=1, batch_s=0.5):
        for t in live.feed(batch):
            when[t.epc] = live.now_s
    offline = {t.epc: t.position_m for t in get_method("paper").locate(
        simulate(scene, params, seed=1)).tags}
    final = live.finish()
    end = scene.spins[0].t_end_s
    # each array as soon as the beam is past its last reference: front ~54 s, back ~114 s
    assert sum(w < end - 2 for w in when.values()) >= 0.75 * len(scene.targets), when
    assert min(when.values()) < 60
    for t in final.tags:
        assert t.position_m == pytest.approx(offline[t.epc], abs=1e-9)


def test_live_uses_the_encoder_reports():
    from antspin.capture import Capture

    scene = S.scene_2d()
    spin = scene.spins[0]
    reads = S.ideal_reads(scene, true_start_offset_s=3.0)
    t = np.arange(spin.t_start_s, spin.t_end_s + 0.5, 0.5)
    motion = {"A": (t, spin.start_azimuth_rad + spin.rate_rad_s * (t - spin.t_start_s - 3.0))}
    offline = get_method("paper", correct_time=False).locate(Capture(scene, reads, motion=motion))
    live = LiveLocator(scene, "paper", motion=motion, correct_time=False)
    for batch, now in batches(reads):
        live.feed(batch, now_s=now)
    for a, b in zip(live.finish().tags, offline.tags, strict=True):
        assert a.position_m == pytest.approx(b.position_m, abs=1e-9) and a.error_m < 0.01


def test_live_keeps_the_capture_warnings_of_what_it_located():
    """A live spin's estimates carry the capture warnings its locates raised, as offline:
    `fused` in Wang's room (no reference) locates every target at the antenna's height and
    says that nothing measured its systematic error."""
    from pathlib import Path

    from antspin.sim import load_scene, simulate

    scene, params = load_scene(Path(__file__).resolve().parents[1] / "assets" / "scenes" / "wang-room.json")
    cap = simulate(scene, params, seed=0)
    live = LiveLocator(cap.scene, method="fused")
    for batch, now in batches(cap.reads, batch_s=2.0):
        live.feed(batch, now_s=now)
    final = live.finish()
    assert all(t.located for t in final.tags)
    assert "errors_unmeasured" in final.warnings
    assert final.warnings == get_method("fused").locate(cap).warnings
