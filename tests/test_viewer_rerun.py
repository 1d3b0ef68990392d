"""The Rerun viewer: what `log_capture` writes, read back with Rerun's own reader; the live
spin; the `view` command and its sinks (what actually listens, and where)."""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import synthetic

rr = pytest.importorskip("rerun")
pytest.importorskip("rerun.chunk")

from antspin.capture import Capture, write_capture  # noqa: E402
from antspin.methods import get_method  # noqa: E402
from antspin.reads import Reads  # noqa: E402
from antspin.scene import Shelf  # noqa: E402
from app.viewer import model, sinks  # noqa: E402
from app.viewer import rerun_view as rv  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "assets" / "scenes"


def _with_shelves(scene):
    size, layers = np.array([1.5, 0.26, 0.89]), (0.0, 0.3, 0.6, 0.89)
    shelves = [Shelf("S1", np.array([0.0, 0.88, 0.445]), size, 0.0, layers),
               Shelf("S2", np.array([0.0, -0.88, 0.445]), size, 0.0, layers)]
    return dataclasses.replace(scene, shelves=shelves)


@pytest.fixture(scope="module")
def capture_2d() -> Capture:
    scene = _with_shelves(synthetic.scene_2d(side_tags=True))
    return synthetic.capture(scene)


@pytest.fixture(scope="module")
def estimates_2d(capture_2d):
    return get_method("paper").locate(capture_2d)


def _chunks(path: Path) -> dict[str, list]:
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for c in RrdReader(path).stream():
        out.setdefault(c.entity_path, []).append(c)
    return out


def _temporal_rows(chunks, component: str) -> list:
    """All (time_ns, value) rows of one component of an entity, time-sorted."""
    rows = []
    for c in chunks:
        if c.is_static:
            continue
        rb = c.to_record_batch()
        if component not in rb.schema.names:
            continue
        times = rb.column("capture_time").cast("int64").to_pylist()
        for t, v in zip(times, rb.column(component).to_pylist(), strict=True):
            if v is not None:
                rows.append((t, v))
    return sorted(rows, key=lambda r: r[0])


def _static(chunks, component: str):
    for c in chunks:
        if c.is_static:
            rb = c.to_record_batch()
            if component in rb.schema.names:
                return rb.column(component).to_pylist()[-1]
    return None


@pytest.fixture(scope="module")
def rrd_2d(tmp_path_factory, capture_2d, estimates_2d) -> Path:
    path = tmp_path_factory.mktemp("rrd") / "cap.rrd"
    rv.save_rrd(path, capture_2d, estimates_2d)
    return path


def test_rrd_verifies_and_has_a_blueprint(rrd_2d):
    from rerun.chunk import RrdReader

    out = subprocess.run([sinks.rerun_binary(), "rrd", "verify", str(rrd_2d)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    reader = RrdReader(rrd_2d)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1


def test_scene_entities(rrd_2d, capture_2d):
    ch = _chunks(rrd_2d)
    for path in ("/world", "/world/shelves/S1", "/world/shelves/S2", "/world/antennas/A",
                 "/world/antennas/A/stand", "/world/antennas/A/turntable", "/world/antennas/A/rotor",
                 "/world/antennas/A/rotor/panel/body", "/world/antennas/A/rotor/panel/beam",
                 "/world/tags/references", "/world/tags/truth", "/world/tags/located", "/world/tags/errors",
                 "/world/rays/A1", "/world/reads", "/legend"):
        assert path in ch, path
    # The shelf is boards at layers_z + two sides + two rails, not one box: many triangles.
    tri = _static(ch["/world/shelves/S1"], "Mesh3D:triangle_indices")
    assert len(tri) == (4 + 2 + 2) * 12
    refs = _static(ch["/world/tags/references"], "Points3D:positions")
    assert len(refs) == len(capture_2d.scene.references)
    # Ground truth: one instanced label per target.
    poses = _static(ch["/world/tags/truth"], "InstancePoses3D:translations")
    assert len(poses) == len(capture_2d.scene.targets)


def test_turntable_rotates_over_time(rrd_2d, capture_2d):
    rows = _temporal_rows(_chunks(rrd_2d)["/world/antennas/A/rotor"], "Transform3D:quaternion")
    spin = capture_2d.scene.spins[0]
    assert len(rows) > spin.duration_s / 0.06  # sampled every 0.05 s
    rot = capture_2d.rotation(spin)
    for t_ns, q in rows[:: max(1, len(rows) // 7)]:
        x, y, z, w = q[0]
        az = 2 * math.atan2(z, w)
        expect = float(rot.azimuth_rad(min(max(t_ns / 1e9, spin.t_start_s), spin.t_end_s)))
        assert abs((az - expect + math.pi) % (2 * math.pi) - math.pi) < 1e-4


def test_beam_is_the_pattern_lobe(rrd_2d, capture_2d):
    ch = _chunks(rrd_2d)["/world/antennas/A/rotor/panel/beam"]
    v = np.array(_static(ch, "Mesh3D:vertex_positions"))
    length = model.lobe_length_m(capture_2d.scene)
    assert v[:, 0].max() == pytest.approx(length, rel=1e-3)  # boresight: full length
    # Every vertex lies on r = L cos^q(az) cos^q(el), q from the 70 deg default beamwidth,
    # so the lobe is half as long (3 dB down, one way) at +-35 deg.
    q = model.cos_exponent(math.radians(70))
    assert math.cos(math.radians(35)) ** q == pytest.approx(0.5)
    r = np.linalg.norm(v, axis=1)
    ok = r > 1e-4 * length
    az = np.arctan2(v[ok, 1], v[ok, 0])
    el = np.arcsin(np.clip(v[ok, 2] / r[ok], -1, 1))
    np.testing.assert_allclose(r[ok], length * np.cos(az) ** q * np.cos(el) ** q, atol=1e-5)
    # Bright while the antenna spins.
    alpha = [q[0] & 0xFF for _, q in _temporal_rows(ch, "Mesh3D:albedo_factor")]
    assert max(alpha) > min(alpha)


def test_located_tags_values_and_reveal(rrd_2d, capture_2d, estimates_2d):
    ch = _chunks(rrd_2d)
    rows = _temporal_rows(ch["/world/tags/located"], "Points3D:positions")
    located = [t for t in estimates_2d.tags if t.located]
    counts = [len(v) for _, v in rows]
    assert counts == sorted(counts) and counts[-1] == len(located)  # tags appear, never vanish
    assert rows[0][0] / 1e9 > capture_2d.scene.spins[0].t_start_s  # none before the beam passes
    final = np.array(rows[-1][1])
    for t in located[::5]:
        assert np.min(np.linalg.norm(final - t.position_m, axis=1)) < 1e-5
    colours = _temporal_rows(ch["/world/tags/located"], "Points3D:colors")[-1][1]
    good = rv.rgba32(model.QUALITY["good"][0])
    assert sum(c == good for c in colours) == sum(model.quality(t) == "good" for t in located)
    rays = _temporal_rows(ch["/world/rays/A1"], "LineStrips3D:strips")[-1][1]
    with_bearing = sum(s.bearing_rad is not None for t in estimates_2d.tags + estimates_2d.references
                       for s in t.spins.values())
    assert len(rays) == with_bearing


def test_traces_of_a_tag(rrd_2d, capture_2d, estimates_2d):
    ch = _chunks(rrd_2d)
    tag = estimates_2d.tags[0]
    est = tag.spins["A1"]
    base = f"/traces/{tag.epc}/A1"
    reads = _temporal_rows(ch[f"{base}/reads"], "Scalars:scalars")
    assert len(reads) == est.fit.t_s.size
    # the kept reads are coloured apart from the others
    colours = [c[0] for _, c in _temporal_rows(ch[f"{base}/reads"], "SeriesPoints:colors")]
    kept = rv.rgba32(model.TRACE["kept"])
    assert sum(c == kept for c in colours) == int(est.fit.kept.sum())
    fit = _temporal_rows(ch[f"{base}/fit"], "Scalars:scalars")
    assert len(fit) == int(est.fit.kept.sum()) and all(len(v) == 2 for _, v in fit)  # denoised + parabola
    t_mid, (denoised, parabola) = fit[len(fit) // 2]
    assert parabola == pytest.approx(float(est.fit.curve(t_mid / 1e9)), abs=1e-6)
    peak = _temporal_rows(ch[f"{base}/peak"], "Scalars:scalars")
    assert any(abs(v[0] - est.peak_rssi_dbm) < 1e-9 and abs(t / 1e9 - est.peak_t_s) < 1e-6 for t, v in peak)
    names = _temporal_rows(ch[f"{base}/fit"], "SeriesLines:names")
    assert names[0][1] == ["wavelet-denoised", "fitted parabola"]
    assert f"{base}/window" in ch and f"{base}/phase" in ch  # synthetic reads carry phase
    info = _static(ch[f"/traces/{tag.epc}/info"], "TextDocument:text")[0]
    assert tag.epc in info and "bearing" in info


def test_a_lobe_straddling_the_start_stays_on_the_capture_clock(capture_2d, estimates_2d):
    spin = capture_2d.scene.spins[0]
    side = [t for t in estimates_2d.tags if t.plane == "side"]
    trs = model.traces(capture_2d, dataclasses.replace(estimates_2d, tags=side, references=[]))
    assert trs
    for tr in trs:
        finite = tr.fit_t_s[np.isfinite(tr.fit_dbm)]
        assert finite.min() >= spin.t_start_s - 1e-6 and finite.max() <= spin.t_end_s + 1e-6
    # a lobe that wraps is drawn in two pieces
    assert any(np.isnan(tr.fit_dbm).any() for tr in trs)


def test_wang_zone_and_theta_max(tmp_path, capture_2d):
    est = get_method("wang").locate(capture_2d)
    path = tmp_path / "wang.rrd"
    rv.save_rrd(path, capture_2d, est)
    ch = _chunks(path)
    tag = next(t for t in est.tags if t.spins and t.spins["A1"].bearing_rad is not None)
    base = f"/traces/{tag.epc}/A1"
    assert f"{base}/zone" in ch
    marks = _temporal_rows(ch[f"{base}/peak"], "SeriesPoints:colors")
    assert rv.rgba32(model.TRACE["theta_max"]) in [c[0] for _, c in marks]


def test_logging_the_throughput_capture_keeps_every_tag_and_read(tmp_path):
    """The 1,000-tag capture `make bench` times (``antspin bench viewer``): one trace per tag."""
    from app.bench.captures import throughput_capture

    cap = throughput_capture()
    est = get_method("paper").locate(cap)
    timings = rv.save_rrd(tmp_path / "bench.rrd", cap, est)
    assert set(timings) == {"scene", "reads", "estimates", "traces", "total"}
    ch = _chunks(tmp_path / "bench.rrd")
    traces = [p for p in ch if p.endswith("/reads") and p.startswith("/traces/")]
    assert len(traces) == len(cap.scene.tags)
    assert sum(len(_temporal_rows(ch[p], "Scalars:scalars")) for p in traces) == len(cap.reads)


# ---------------------------------------------------------------------------- live


def _short_scene(seconds: float = 25.0):
    from antspin.sim import load_scene

    scene, params = load_scene(SCENES / "paper-2d.json")
    s = scene.spins[0]
    end = s.t_start_s + seconds
    spin = dataclasses.replace(s, t_end_s=end, sweep_rad=s.sweep_rad * seconds / s.duration_s)
    return dataclasses.replace(scene, spins=[spin]), params


@pytest.mark.parametrize("flush_every_s", [0.0, math.inf], ids=["each batch (viewer)", "at the end (file)"])
def test_live_spin_streams_reads_and_estimates(tmp_path, flush_every_s):
    from app.viewer.live import LiveSpin, log_live

    scene, params = _short_scene(60.0)  # the beam passes the last reference at about 52 s
    rec = rv.new_recording()
    path = tmp_path / "live.rrd"
    rec.save(str(path), default_blueprint=rv.blueprint(Capture(scene, Reads.empty()), None))
    spin = LiveSpin(scene, params, seed=3, speed=math.inf)
    stats = log_live(rec, spin, flush_every_s=flush_every_s)
    rec.flush()
    rec.disconnect()
    assert stats.batches > 100 and stats.reads > 1000
    assert len(stats.latency_s) == stats.reads  # every read went through a Rerun call
    assert stats.located_live > 0  # some tags located while the antenna turned
    ch = _chunks(path)
    n_reads = sum(len(_temporal_rows(v, "Scalars:scalars")) for k, v in ch.items()
                  if k.startswith("/traces/") and k.endswith("/reads"))
    assert n_reads == stats.reads
    rotor = _temporal_rows(ch["/world/antennas/A/rotor"], "Transform3D:quaternion")
    assert len(rotor) >= stats.batches - 1  # the antenna turns batch by batch
    located = _temporal_rows(ch["/world/tags/located"], "Points3D:positions")
    assert located and len(located[-1][1]) == sum(t.located for t in spin.final.tags)


def test_replayed_capture_locates_tags_while_the_beam_turns(tmp_path, capture_2d):
    from app.viewer.live import log_live, replay

    rec = rv.new_recording()
    path = tmp_path / "replay.rrd"
    rec.save(str(path))
    spin = replay(capture_2d, speed=math.inf)
    stats = log_live(rec, spin)
    rec.flush()
    rec.disconnect()
    assert stats.reads == len(capture_2d.reads)
    rows = _temporal_rows(_chunks(path)["/world/tags/located"], "Points3D:positions")
    end = capture_2d.scene.spins[0].t_end_s
    assert rows[0][0] / 1e9 < end - 30  # some located well before the spin ends
    assert len(rows[-1][1]) == len(capture_2d.scene.targets)


def test_a_live_spin_boxes_its_implausible_tags_as_a_recording_does(tmp_path):
    from antspin.capture import read_capture
    from app.viewer.live import log_live, replay

    capture = read_capture(Path(__file__).resolve().parents[1] / "captures" / "paper-2d-sample")
    rec = rv.new_recording()
    path = tmp_path / "replay.rrd"
    rec.save(str(path))
    spin = replay(capture, method="paper", speed=math.inf)  # the paper's method leaves some implausible
    log_live(rec, spin, flush_every_s=math.inf)
    rec.flush()
    rec.disconnect()
    bad = spin.final.implausible_tags
    assert bad, "the sample has no implausible tag left to draw"
    rows = _temporal_rows(_chunks(path)["/world/tags/implausible"], "Boxes3D:centers")
    assert len(rows[-1][1]) == len(bad)
    np.testing.assert_allclose(sorted(map(tuple, rows[-1][1])), sorted(tuple(t.position_m) for t in bad),
                               atol=1e-4)


def test_live_spin_paced_at_real_time_logs_every_read():
    """At 1x the reads are released on the capture clock (latency: ``antspin bench viewer``)."""
    from antspin.sim import simulate
    from app.viewer.live import LiveSpin, RerunLive

    scene, params = _short_scene(6.0)
    rec = rv.new_recording()
    rec.memory_recording()
    spin = LiveSpin(scene, params, seed=1, speed=1.0)
    live = RerunLive(rec, spin)
    live.start()
    for step in spin:
        live.step(step)
    assert not spin.stopped_early
    assert live.stats.reads == len(simulate(scene, params, seed=1).reads) > 0
    assert len(live.stats.latency_s) == live.stats.reads


# ---------------------------------------------------------------------------- CLI and sinks


def _parser():
    from app.viewer.cli import register

    p = argparse.ArgumentParser(prog="antspin")
    register(p.add_subparsers(dest="command", required=True))
    return p


def test_register_sets_func_and_flags():
    p = _parser()
    a = p.parse_args(["view", "cap", "--method", "wang", "--save", "x.rrd"])
    assert callable(a.func) and a.method == "wang" and a.save == Path("x.rrd")
    a = p.parse_args(["view", "cap", "--connect"])
    assert a.connect.startswith("rerun+http://127.0.0.1")
    a = p.parse_args(["studio", "--port", "0"])
    assert callable(a.func) and a.host == "127.0.0.1" and a.port == 0
    with pytest.raises(SystemExit):
        p.parse_args(["view", "cap", "--save", "x.rrd", "--serve"])


def test_view_save_and_no_display(tmp_path, capture_2d, monkeypatch):
    folder = write_capture(tmp_path / "cap2d", capture_2d)
    out = tmp_path / "out.rrd"
    a = _parser().parse_args(["view", str(folder), "--save", str(out)])
    assert a.func(a) == 0 and out.stat().st_size > 10_000
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.chdir(tmp_path)
    a = _parser().parse_args(["view", str(folder), "--method", "wang"])
    assert a.func(a) == 0 and (tmp_path / "cap2d.rrd").exists()


def test_serve_binds_loopback_only(tmp_path, capture_2d):
    """`antspin view --serve`: the web viewer and its gRPC port listen on 127.0.0.1 only."""
    folder = write_capture(tmp_path / "cap", capture_2d)
    code = "import sys; from app.viewer.cli import main; sys.exit(main(sys.argv[1:]))"
    # free ports, not the defaults: another test (or a demo left running) may hold 9090
    ports = ["--web-port", str(sinks.free_port()), "--grpc-port", str(sinks.free_port())]
    proc = subprocess.Popen([sys.executable, "-c", code, "view", str(folder), "--serve", *ports], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        url, deadline = None, time.monotonic() + 60
        lines = []
        while time.monotonic() < deadline:
            line = proc.stdout.readline()
            lines.append(line)
            m = re.search(r"http://127\.0\.0\.1:(\d+)/\?url=rerun%2Bhttp%3A%2F%2F127\.0\.0\.1%3A(\d+)", line)
            if m:
                url = m
            if "serving at" in line:
                break
        assert url is not None, "".join(lines)
        web, grpc = int(url.group(1)), int(url.group(2))
        assert sinks.listening(web) == ["127.0.0.1"]
        assert sinks.listening(grpc) == ["127.0.0.1"]
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as r:
            assert r.status == 200
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(20)
    assert not sinks.listening(web) and not sinks.listening(grpc)


def test_spawned_viewer_binds_loopback(tmp_path):
    if not os.path.exists("/usr/share/vulkan/icd.d") and not os.environ.get("DISPLAY"):
        pytest.skip("no Vulkan driver (mesa-vulkan-drivers) for a headless viewer")
    with sinks.headless_viewer(640, 360, log=tmp_path / "viewer.log") as v:
        assert sinks.listening(v.grpc_port) == ["127.0.0.1"]
        rec = rv.new_recording()
        rec.connect_grpc(v.url)
        rec.log("world/p", rr.Points3D([[0, 0, 0]]))
        rec.flush()
    assert not sinks.listening(v.grpc_port)


def test_uncertainty_ellipsoids(tmp_path):
    # the math: principal axes and 95 % half sizes of a rotated covariance, on a plane (2 dof:
    # sqrt(chi2.ppf(0.95, 2)) = 2.448 sigmas) and in 3-D (2.796)
    from antspin.estimate import TagEstimate

    rot = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    cov = rot @ np.diag([0.01**2, 0.03**2, 0.0]) @ rot.T
    half, quat = rv.uncertainty_ellipsoids([TagEstimate("E1", covariance_m2=cov, plane="P")])
    assert sorted(half[0]) == pytest.approx([0.002, 0.02448, 0.07343], rel=1e-3)
    half3, _ = rv.uncertainty_ellipsoids([TagEstimate("E1", covariance_m2=cov)])
    assert max(half3[0]) == pytest.approx(0.03 * 2.7955, rel=1e-3)
    from scipy.spatial.transform import Rotation

    axes = Rotation.from_quat(quat[0]).as_matrix()
    assert np.all(np.linalg.det(axes) > 0)
    longest = axes[:, int(np.argmax(half[0]))]
    assert abs(longest @ rot[:, 1]) == pytest.approx(1.0, abs=1e-6)
    # and in the recording: one ellipsoid per located tag of a method with covariances
    fcc = tuple(902.75 + 0.5 * k for k in range(50))
    cap = synthetic.capture(synthetic.scene_2d(), channels_mhz=fcc)
    est = get_method("multichannel").locate(cap)
    rv.save_rrd(tmp_path / "m.rrd", cap, est)
    rows = _temporal_rows(_chunks(tmp_path / "m.rrd")["/world/tags/uncertainty"], "Ellipsoids3D:centers")
    assert len(rows[-1][1]) == sum(t.located for t in est.tags)
    # the baselines carry no covariance, so no ellipsoids
    rv.save_rrd(tmp_path / "p.rrd", cap, get_method("paper").locate(cap))
    assert "/world/tags/uncertainty" not in _chunks(tmp_path / "p.rrd")


def test_bulk_columns_equal_what_rerun_builds_row_by_row():
    """The columns built from buffers (strips of rays and error lines; the tag labels'
    quaternions) hold what Rerun's own conversion and the matrix formula give."""
    from scipy.spatial.transform import Rotation

    from app.viewer.meshes import quats_xyzw, tag_rotations
    from app.viewer.rerun_columns import strips_column

    rng = np.random.default_rng(3)
    strips = rng.normal(size=(40, 2, 3)).astype(np.float32)
    counts = np.array([0, 3, 17, 20, 0])
    ours = strips_column(strips, counts)
    theirs = next(iter(rr.LineStrips3D.columns(strips=strips).partition(counts)))
    assert ours.component_descriptor() == theirs.component_descriptor()
    assert ours.as_arrow_array().equals(theirs.as_arrow_array())

    rot = Rotation.random(500, random_state=4)
    q = quats_xyzw(rot.as_matrix())
    assert np.allclose(np.abs(np.sum(q * rot.as_quat(), axis=1)), 1.0)  # the same rotation, up to sign
    normals = np.r_[rng.normal(size=(50, 3)), [[0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]]
    r = tag_rotations(normals)
    assert np.allclose(r[:, :, 0], normals / np.linalg.norm(normals, axis=1)[:, None])  # +x to the normal
    assert np.allclose(r[:, 2, 1], 0.0)  # long side horizontal
    assert np.allclose(np.linalg.det(r), 1.0)
