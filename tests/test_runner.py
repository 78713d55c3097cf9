"""Tests for runner.py, video.py and the ``msmtn-mj run`` command."""

import os
import re
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import mujoco
import numpy as np
import pytest

from msmtn_mj.app import cli
from msmtn_mj.app.runner import RunError, Schedule, Simulation, format_summary, run_scene
from msmtn_mj.app.video import VideoWriter, apng_frame_count

ROOT = Path(__file__).resolve().parents[1]
SQUARE = ROOT / "models" / "square_membrane" / "scene.xml"
GRIPPER = ROOT / "models" / "gripper_drum" / "scene.xml"


pytestmark = pytest.mark.usefixtures("no_callback_left")  # tests/conftest.py


def headless_env(**extra) -> dict:
    """The environment without a display, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL")}
    env.update(extra)
    return env


def msmtn_mj_run(*args, env=None, cwd=None) -> subprocess.CompletedProcess:
    """``python -m msmtn_mj run ARGS`` in a fresh process."""
    return subprocess.run(
        [sys.executable, "-m", "msmtn_mj", "run", *map(str, args)],
        capture_output=True, text=True, env=env or headless_env(), cwd=cwd, timeout=120,
    )  # fmt: skip


def test_schedules():
    """Constant, ramp (held at both ends) and sine (offset until its start) schedules."""
    assert Schedule.parse("2.5", where="w")(7.0) == 2.5
    ramp = Schedule.parse("ramp(0,10,1,3)", where="w")
    assert [ramp(t) for t in (0.0, 1.0, 2.0, 3.0, 9.0)] == [0.0, 0.0, 5.0, 10.0, 10.0]
    sine = Schedule.parse("sine(1,2,0.25,1)", where="w")
    assert sine(0.5) == 1.0 and np.isclose(sine(2.0), 3.0)
    for bad in ("ramp(0,1,2,1)", "ramp(0,1)", "sine(1)", "fast"):
        with pytest.raises((RunError, ValueError)):
            Schedule.parse(bad, where="w")


def scene_with(directives: str, tmp_path) -> Path:
    """A copy of the square scene with other run directives."""
    text = SQUARE.read_text().replace('data="steps=3000 xfrc:square_60=0,0,-0.1"', f'data="{directives}"')
    path = tmp_path / "scene.xml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("directives", "match"),
    [
        ("speed=3", "unknown directive 'speed'"),
        ("steps=many", "whole number"),
        ("xfrc:nobody=0,0,1", "no body 'nobody'"),
        ("xfrc:square_60=0,1", "fx,fy,fz"),
        ("ctrl:motor=1", "no actuator 'motor'"),
        ("pressure:drum=ramp(0,1,0,1)", "no membrane 'drum'"),
        ("indent:square=floor", "not a sphere"),
    ],
)
def test_bad_directives_raise_run_error(directives, match, tmp_path):
    """Each malformed run directive is a RunError that names it."""
    with pytest.raises(RunError, match=match):
        Simulation(scene_with(directives, tmp_path))


@pytest.mark.parametrize("name", ["msmtn_run", "msmtn-runs", "MSMTN-RUN", "msmnt-run"])
def test_misspelt_run_directives_text_names_the_right_one(name, tmp_path):
    """A directives text named one or two edits from ``msmtn-run`` is refused (its load would go missing)."""
    path = scene_with("steps=3000 xfrc:square_60=0,0,-0.1", tmp_path)
    path.write_text(path.read_text().replace('name="msmtn-run"', f'name="{name}"'))
    with pytest.raises(RunError, match=f"custom text '{name}' is not read: .* named 'msmtn-run'"):
        Simulation(path)


def test_run_on_a_file_that_is_not_a_scene_says_so(capsys):
    """``msmtn-mj run README.md``: exit status 2, one line saying it is not an MJCF/XML scene."""
    assert cli.main(["run", str(ROOT / "README.md"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "README.md' is not an MJCF/XML scene" in err and "decoder" not in err and err.count("\n") == 1


def test_run_scene_summary_and_table():
    """The summary has the run's numbers, the table the scene's directives, the schedules were applied."""
    summary = run_scene(GRIPPER, steps=300, progress=False, callback="python")
    assert summary["steps"] == 300 and np.isclose(summary["sim_time"], 300 * summary["timestep"])
    assert summary["wall_time"] > 0 and summary["realtime_factor"] > 0 and summary["warnings"] == {}
    drum = summary["membranes"]["drum"]
    assert drum["model"] == "msmtn" and drum["triangles"] == 128
    assert drum["peak_deflection"] >= drum["deflection"] > 0 and drum["energy"] > 0
    assert {"contact_force", "indentation"} <= set(drum)
    table = summary["table"]
    assert len(table) == 9 and table[0]["t"] == 0.0 and table[-1]["t"] == pytest.approx(0.06)
    assert table[-1]["ctrl:press"] == pytest.approx(-0.035 * (0.06 - 0.05) / 0.6)
    text = format_summary(summary)
    for needle in ("real-time factor", "membrane drum", "deflection", "indentation", "ctrl:press"):
        assert needle in text


@pytest.mark.slow
def test_model_override_runs_mujocos_membrane():
    """--model mujoco-flex: the same scene with MuJoCo's own membrane deflects alike under the same force."""
    ours = run_scene(SQUARE, steps=200, progress=False, callback="python")
    flex = run_scene(SQUARE, steps=200, progress=False, model="mujoco-flex")
    assert flex["membranes"]["square"]["model"] == "mujoco-flex"
    a, b = ours["membranes"]["square"]["deflection"], flex["membranes"]["square"]["deflection"]
    assert abs(a - b) < 0.05 * a  # MSMTN is CST-exact at small strain; both are StVK-like here


def test_progress_bar_goes_to_the_stream(capsys):
    """The progress bar is plain text on the given stream, ending with a newline."""
    import io

    stream = io.StringIO()
    run_scene(SQUARE, steps=5, progress=True, stream=stream, callback="python")
    assert stream.getvalue().endswith("\n") and "5/5 steps" in stream.getvalue()


def test_viewer_without_a_display_is_a_clean_error(monkeypatch, capsys):
    """--viewer with no display: exit status 2 and one line saying why, no traceback."""
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    if sys.platform.startswith("linux"):
        assert cli.main(["run", str(SQUARE), "--steps", "2", "--viewer", "--quiet"]) == 2
        err = capsys.readouterr().err
        assert "needs a display" in err and "Traceback" not in err


def test_missing_scene_is_a_clean_error(capsys):
    """A scene file that does not exist: exit status 2, its name in the message."""
    assert cli.main(["run", "no/such/scene.xml"]) == 2
    assert "no/such/scene.xml" in capsys.readouterr().err


@pytest.mark.slow
def test_command_runs_a_bundled_scene():
    """``msmtn-mj run`` on the square for a few steps: exit status 0 and the summary on stdout."""
    result = msmtn_mj_run(SQUARE, "--steps", 5)
    assert result.returncode == 0, result.stderr
    for needle in ("steps            5 x 0.0004 s", "real-time factor", "membrane square", "MuJoCo warnings  none"):
        assert needle in result.stdout
    assert "5/5 steps" in result.stderr  # the progress bar
    # a fresh process: it says it prepares the native callback before the bar starts, and how long it took
    prepared, ready = result.stderr.find("preparing the native callback"), result.stderr.find("callback ready in")
    assert 0 <= prepared < ready < result.stderr.find("5/5 steps"), result.stderr


def test_the_progress_estimate_leaves_out_the_first_step():
    """A slow first step (compilation, first-call work) does not enter the bar's time estimate."""
    import io

    from msmtn_mj.app.runner import _Progress

    bar = _Progress(1000, io.StringIO(), True)
    time.sleep(0.3)  # the first step
    bar.update(1, 0.001)
    bar.update(2, 0.002)
    assert bar.bar.format_dict["elapsed"] < 0.2  # the rate (and so the remaining time) starts after it
    bar.close(2, 0.002)


@pytest.mark.slow
def test_video_headless(tmp_path):
    """--video out.png with no display: an animated PNG (EGL or OSMesa), or a clean error where neither works."""
    pytest.importorskip("PIL.Image", reason="animated PNG needs Pillow (the video extra)")
    out = tmp_path / "square.png"
    result = msmtn_mj_run(SQUARE, "--steps", 170, "--video", out, "--quiet")
    if result.returncode == 2 and "cannot render offscreen" in result.stderr:
        pytest.skip(f"no offscreen OpenGL here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    assert apng_frame_count(out) == 3 and "(3 frames)" in result.stdout


@pytest.mark.slow
def test_video_with_an_unusable_backend_is_a_clean_error(tmp_path):
    """MUJOCO_GL=glfw without a display cannot render: exit status 2, the remedy named, no traceback."""
    if not sys.platform.startswith("linux"):
        pytest.skip("GLFW needs no X display off Linux")
    result = msmtn_mj_run(SQUARE, "--steps", 2, "--video", tmp_path / "v.png", env=headless_env(MUJOCO_GL="glfw"))
    assert result.returncode == 2
    assert "cannot render offscreen" in result.stderr and "MUJOCO_GL=egl" in result.stderr
    assert "Traceback" not in result.stderr


def png_chunks(path: Path) -> tuple[int, int, list[bytes]]:
    """``(width, height, chunk kinds)`` of a PNG file, checking every chunk's CRC (independently of Pillow)."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    at, kinds, size = 8, [], None
    while at < len(data):
        (length,) = struct.unpack(">I", data[at : at + 4])
        kind, body = data[at + 4 : at + 8], data[at + 8 : at + 8 + length]
        (crc,) = struct.unpack(">I", data[at + 8 + length : at + 12 + length])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF, kind
        if kind == b"IHDR":
            size = struct.unpack(">II", body[:8])
        kinds.append(kind)
        at += 12 + length
    return size[0], size[1], kinds


def test_apng_writer_round_trip(tmp_path):
    """Frames written by VideoWriter decode back to the same pixels, in order, as an animated PNG."""
    image = pytest.importorskip("PIL.Image", reason="animated PNG needs Pillow (the video extra)")
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8) for _ in range(3)]
    with VideoWriter(tmp_path / "v.apng", 8, 6, fps=10) as writer:
        for frame in frames:
            writer.write(frame)
    width, height, kinds = png_chunks(tmp_path / "v.apng")
    assert (width, height) == (8, 6) and kinds.count(b"fcTL") == 3 and b"acTL" in kinds
    assert apng_frame_count(tmp_path / "v.apng") == 3 and writer.frames == 3
    with image.open(tmp_path / "v.apng") as decoded:
        for k, frame in enumerate(frames):
            decoded.seek(k)
            np.testing.assert_array_equal(np.asarray(decoded.convert("RGB")), frame)


def test_mp4_writer_round_trip(tmp_path):
    """An .mp4 through imageio-ffmpeg holds every frame at the given size; flat colours survive the lossy codec."""
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg", reason="mp4 needs imageio-ffmpeg (the video extra)")
    colours = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (128, 128, 128)]
    with VideoWriter(tmp_path / "v.mp4", 32, 16, fps=10) as writer:
        for colour in colours:
            writer.write(np.broadcast_to(np.array(colour, dtype=np.uint8), (16, 32, 3)))
    reader = imageio_ffmpeg.read_frames(str(tmp_path / "v.mp4"))
    meta = next(reader)
    decoded = [np.frombuffer(raw, dtype=np.uint8).reshape(16, 32, 3) for raw in reader]
    assert tuple(meta["size"]) == (32, 16) and len(decoded) == len(colours)
    for colour, frame in zip(colours, decoded):
        assert np.abs(frame.reshape(-1, 3).mean(axis=0) - colour).max() < _LOSSY_COLOUR_TOL


#: H.264 in yuv420p shifts flat primaries by a few levels (chroma subsampling and the RGB/YUV round trip).
_LOSSY_COLOUR_TOL = 12.0


def test_frame_of_the_wrong_shape_is_refused(tmp_path):
    """A frame that is not (height, width, 3) is a ValueError naming the shapes."""
    pytest.importorskip("PIL.Image", reason="animated PNG needs Pillow (the video extra)")
    with VideoWriter(tmp_path / "v.png", 8, 6) as writer:
        with pytest.raises(ValueError, match=r"frame: expected shape \(6, 8, 3\)"):
            writer.write(np.zeros((8, 6, 3), dtype=np.uint8))
        writer.write(np.zeros((6, 8, 3), dtype=np.uint8))


def test_video_without_its_package_names_the_extra(tmp_path, monkeypatch):
    """An .mp4 without imageio-ffmpeg is refused with the package and the extra that provides it."""
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import of it raises ImportError
    with pytest.raises(ImportError, match="needs imageio-ffmpeg.*msmtn_mj\\[video\\]"):
        VideoWriter(tmp_path / "v.mp4", 8, 6)


def test_apng_needs_no_extra_package(tmp_path, monkeypatch):
    """The animated PNG is written without Pillow (the writer is the package's own)."""
    monkeypatch.setitem(sys.modules, "PIL", None)
    monkeypatch.setitem(sys.modules, "PIL.Image", None)
    with VideoWriter(tmp_path / "v.png", 8, 6) as writer:
        writer.write(np.zeros((6, 8, 3), dtype=np.uint8))
    assert png_chunks(tmp_path / "v.png")[2][-1] == b"IEND"


def test_apng_frames_stream_to_disk(tmp_path):
    """After each write the file on disk alone is a valid APNG of the frames so far: a killed run keeps them."""
    image = pytest.importorskip("PIL.Image", reason="decoding needs Pillow")
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 256, size=(6, 8, 3), dtype=np.uint8) for _ in range(4)]
    path = tmp_path / "v.png"
    writer = VideoWriter(path, 8, 6, fps=10)
    sizes = []
    for k, frame in enumerate(frames, start=1):
        writer.write(frame)
        snapshot = tmp_path / f"copy{k}.png"  # what a kill at this point leaves
        snapshot.write_bytes(path.read_bytes())
        sizes.append(snapshot.stat().st_size)
        _, _, kinds = png_chunks(snapshot)
        assert kinds.count(b"fcTL") == k and kinds[-1] == b"IEND"
        with image.open(snapshot) as decoded:
            assert decoded.n_frames == k
            decoded.seek(k - 1)
            np.testing.assert_array_equal(np.asarray(decoded.convert("RGB")), frame)
    writer.close()
    assert np.all(np.diff(sizes) > 0)  # each frame's bytes went to the file as it came


#: Python memory a streaming writer may peak at, in frames: the test's rolled frame, the writer's checked copy,
#: the filtered rows and their zlib output (random pixels do not compress: about a frame), plus slack; a writer
#: that keeps the frames holds all 24.
_STREAM_FRAMES_HELD = 6


def test_apng_memory_is_bounded_by_a_frame(tmp_path):
    """Writing 24 full-size frames peaks at a few frames of Python memory, not at 24."""
    import tracemalloc

    rng = np.random.default_rng(2)
    frame = rng.integers(0, 256, size=(480, 640, 3), dtype=np.uint8)
    tracemalloc.start()
    with VideoWriter(tmp_path / "v.png", 640, 480) as writer:
        for k in range(24):
            writer.write(np.roll(frame, k, axis=1))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert writer.frames == 24 and peak < _STREAM_FRAMES_HELD * frame.nbytes, peak / frame.nbytes


@pytest.mark.parametrize(
    ("name", "match"),
    [("out.xyz", "has suffix '.xyz': use one of .png"), ("missing/out.png", "does not exist; create it"),
     (".", "is a folder: give a file name"), ("old.png", "exists already.*--force")],
)  # fmt: skip
def test_video_path_is_refused_before_the_scene_loads(tmp_path, monkeypatch, capsys, name, match):
    """A --video that cannot be written is refused (exit 2, the cause named) before the scene loads.

    Cases: an unknown suffix, a missing folder, a folder, an existing file without --force (left untouched).
    """
    monkeypatch.chdir(tmp_path)
    (tmp_path / "old.png").write_bytes(b"keep me")
    monkeypatch.setattr(Simulation, "__init__", lambda *a, **k: pytest.fail("the scene was loaded"))
    assert cli.main(["run", str(SQUARE), "--steps", "2", "--quiet", "--video", name]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err) and err.count("\n") == 1, err
    assert (tmp_path / "old.png").read_bytes() == b"keep me"


def test_video_force_overwrites(tmp_path, monkeypatch):
    """With force an existing file passes the check (the writer then replaces it)."""
    (tmp_path / "old.png").write_bytes(b"old")
    from msmtn_mj.app.video import check_video_path

    assert check_video_path(tmp_path / "old.png", force=True) == tmp_path / "old.png"
    with pytest.raises(ValueError, match="exists already"):
        check_video_path(tmp_path / "old.png")


def test_ctrl_c_prints_the_summary_so_far_and_exits_130(monkeypatch, capsys):
    """SIGINT during the steps: the summary of the steps done, one line saying so, no traceback, exit 130."""
    import signal

    step = Simulation.step
    calls = []

    def step_then_ctrl_c(self):
        calls.append(1)
        step(self)
        if len(calls) == 7:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Simulation, "step", step_then_ctrl_c)
    assert cli.main(["run", str(SQUARE), "--steps", "50", "--quiet"]) == cli.INTERRUPTED
    out, err = capsys.readouterr()
    assert "steps            7 x 0.0004 s" in out and "by Ctrl-C after 7 of 50 steps" in out
    assert err == "msmtn-mj run: interrupted (Ctrl-C) after 7 of 50 steps; summary above\n"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_not_a_png_is_refused(tmp_path):
    """apng_frame_count on another file is a ValueError naming it."""
    pytest.importorskip("PIL.Image", reason="reading PNG needs Pillow (the video extra)")
    (tmp_path / "x.png").write_bytes(b"not an image")
    with pytest.raises(ValueError, match="is not a PNG file"):
        apng_frame_count(tmp_path / "x.png")


def test_unknown_model_is_a_clean_error(capsys):
    """--model with a name no membrane model has: exit status 2, the known names listed."""
    assert cli.main(["run", str(SQUARE), "--model", "rubber", "--quiet"]) == 2
    assert "unknown membrane model 'rubber'" in capsys.readouterr().err


def test_auto_takes_the_native_callback_where_it_can(tmp_path):
    """A scene the native callback supports (no flex, joint damping, no pressure) runs natively, like Python.

    The native callback takes one warm-started Newton step per slave and call and re-solves slaves above its
    tolerance, so it agrees with the Python reference to that tolerance, not bitwise.
    """
    native = pytest.importorskip("msmtn_mj.runtime.native")
    if not hasattr(native, "install_native"):
        pytest.skip("msmtn_mj.runtime.native has no install_native")
    from msmtn_mj.material import Material
    from msmtn_mj.mesh import Mesh
    from msmtn_mj.scene.spec import add_membrane

    spec = mujoco.MjSpec()
    spec.option.timestep = 0.0004
    spec.option.gravity = [0, 0, 0]
    mesh = Mesh.grid(1.0, 1.0, 6, 6)
    add_membrane(spec, mesh, Material(80000, 0.4, 0.001, 10), name="sq", fixed=mesh.boundary_vertices(), damping=30)
    spec.add_text(name="msmtn-run", data="xfrc:sq/v24=0,0,-0.1")
    path = tmp_path / "scene.xml"
    path.write_text(spec.to_xml())
    auto = run_scene(path, steps=300, progress=False)
    python = run_scene(path, steps=300, progress=False, callback="python")
    assert (auto["callback"], python["callback"]) == ("native", "python")
    a, b = auto["membranes"]["sq"]["deflection"], python["membranes"]["sq"]["deflection"]
    assert a > 0.01 and abs(a - b) < 1e-6 * b
    flexed = run_scene(SQUARE, steps=2, progress=False)  # a flex: explicit mass damping, native too now
    assert flexed["callback"] == "native"


def test_viewer_opens_once_per_simulation(monkeypatch):
    """Simulation.run(viewer=True) opens one viewer for all calls, syncs every step, closes it on exit."""
    import msmtn_mj.runtime.simulation as simulation

    class FakeViewer:
        opened = 0

        def __init__(self, *_):
            FakeViewer.opened += 1
            self.synced, self.closed = 0, False

        def is_running(self):
            return True

        def sync(self):
            self.synced += 1

        def close(self):
            self.closed = True

    monkeypatch.setattr(simulation, "open_viewer", FakeViewer)
    with Simulation(SQUARE, callback="python") as sim:
        sim.run(3, viewer=True)
        sim.run(2, viewer=True)
        viewer = sim._viewer
    assert FakeViewer.opened == 1 and viewer.synced == 5 and viewer.closed and sim._viewer is None


def test_summary_reports_the_stable_timestep():
    """The run summary shows each membrane's stable timestep, and the bundled square uses a safe fraction.

    The square's Euler limit is about 0.67-0.74 ms (MUJOCO_NOTES.md: 0.673 ms on 11 x 11 vertices at this
    material and mass); the scene runs at 0.4 ms.
    """
    summary = run_scene(SQUARE, steps=5, progress=False)
    dt = summary["membranes"]["square"]["stable_dt"]
    assert 0.6e-3 < dt < 0.8e-3
    assert summary["timestep"] < dt
    assert "stable timestep" in format_summary(summary)


@pytest.mark.slow
def test_implicit_run_settles_where_the_explicit_one_does():
    """--implicit ends at the explicit run's deflection (the static answer) and says it ran implicitly.

    The explicit limit is then not reported. The Python callback's implicit step follows the native one.
    """
    explicit = run_scene(SQUARE, steps=3000, progress=False)
    implicit = run_scene(SQUARE, steps=3000, progress=False, callback="native", implicit=True)
    assert implicit["implicit"] and implicit["callback"] == "native" and not explicit["implicit"]
    a, b = explicit["membranes"]["square"]["deflection"], implicit["membranes"]["square"]["deflection"]
    assert abs(a - b) < 1e-4 * a
    assert implicit["membranes"]["square"]["stable_dt"] is None
    assert "implicit" in format_summary(implicit)
    native = run_scene(SQUARE, steps=100, progress=False, callback="native", implicit=True)
    python = run_scene(SQUARE, steps=100, progress=False, callback="python", implicit=True)
    a, b = native["membranes"]["square"]["deflection"], python["membranes"]["square"]["deflection"]
    assert python["callback"] == "python" and abs(a - b) < 1e-6 * a


def test_timestep_override_keeps_the_scenes_duration_and_contact_off_removes_contact():
    """``timestep=`` (as ``run --advise`` sets it) runs the scene's simulated time; ``contact_off``: no contact."""
    trampoline = ROOT / "models" / "trampoline" / "scene.xml"
    fast = run_scene(GRIPPER, progress=False, timestep=0.002, implicit=True)
    assert fast["timestep"] == 0.002 and fast["steps"] == 400  # 4000 steps of 0.2 ms: 0.8 s
    assert fast["sim_time"] == pytest.approx(0.8)
    assert fast["membranes"]["drum"]["contact_force"] > 1.0  # the finger pressed it
    off = run_scene(trampoline, steps=1500, progress=False, contact_off=("bed",))
    assert "contact_force" not in off["membranes"]["bed"]
    on = run_scene(trampoline, steps=1500, progress=False)
    assert on["membranes"]["bed"]["contacts"] > 0  # the ball lands on the bed by 0.6 s
    with pytest.raises(RunError, match="timestep"):
        run_scene(GRIPPER, progress=False, timestep=-1.0)


def test_ctrl_c_before_the_steps_is_one_line_and_130(monkeypatch, capsys):
    """Ctrl-C while the scene loads (before any step): one line on stderr, no traceback, exit status 130."""

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(Simulation, "__init__", interrupted)
    assert cli.main(["run", str(SQUARE), "--steps", "5", "--quiet"]) == cli.INTERRUPTED
    out, err = capsys.readouterr()
    assert out == "" and err == "msmtn-mj run: interrupted (Ctrl-C) before it finished\n"


@pytest.mark.slow
def test_sigint_to_a_running_command_prints_the_summary_and_exits_130():
    """A real SIGINT to ``msmtn-mj run`` mid-run (native callback, progress bar): summary, one line, status 130."""
    import signal
    import time

    proc = subprocess.Popen(
        [sys.executable, "-m", "msmtn_mj", "run", str(SQUARE), "--steps", "10000000"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=headless_env(),
    )  # fmt: skip
    try:
        deadline, seen = time.monotonic() + 120, ""
        while "steps [" not in seen and time.monotonic() < deadline and proc.poll() is None:
            seen += proc.stderr.read(16)  # the progress bar: the steps have begun
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        err = seen + err
    finally:
        proc.kill()
    assert proc.returncode == cli.INTERRUPTED, err
    assert "Traceback" not in err and "interrupted (Ctrl-C) after" in err
    assert "membrane square" in out and "of 10000000 steps" in out
