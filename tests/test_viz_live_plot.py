"""The matplotlib fallback view: headless rendering and the out-of-process live window."""

from __future__ import annotations

import math

import numpy as np
import pytest

import matplotlib

matplotlib.use("Agg")

from swarm_fg.core.errors import InputError  # noqa: E402
from swarm_fg.core.events import Detection, RobotInfo, RunConfig  # noqa: E402
from swarm_fg.core.live_update import LiveUpdate  # noqa: E402
from swarm_fg.viz.live_plot import LivePlotSink, render_png  # noqa: E402
from swarm_fg.viz.scene import OUTLIER_COLOR, ROBOT_PALETTE  # noqa: E402

CONFIG = RunConfig(robots=tuple(RobotInfo(i) for i in (1, 2, 3)))


def _update(t: float = 2.0, shift: float = 0.0, outlier: bool = True) -> LiveUpdate:
    poses = {rid: np.array([0.5 * math.cos(2 * rid) + shift, 0.5 * math.sin(2 * rid), rid]) for rid in CONFIG.robot_ids}
    covs = {rid: np.diag([0.003, 0.001, 0.01]) for rid in poses}
    dets = ((1, Detection(t, 0.6, 0.4, 2)), (2, Detection(t, 0.9, -0.3, 3)))
    return LiveUpdate(t, poses, covs, dets, (False, outlier), status={"latency_s": 0.004, "crc_errors": 1})


def _has_color(img: np.ndarray, rgb: tuple[float, float, float], tol: float = 0.02) -> bool:
    return bool(np.any(np.all(np.abs(img[..., :3] - np.asarray(rgb)) < tol, axis=-1)))


def test_render_png_headless_draws_robots_and_outliers(tmp_path):
    import matplotlib.image as mpimg

    path = render_png(_update(), tmp_path / "view.png", CONFIG)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = mpimg.imread(path)
    assert img.shape[:2] == (560, 800)  # the default 8 x 5.6 in at 100 dpi
    for i in range(3):  # each robot's body in its palette colour
        assert _has_color(img, ROBOT_PALETTE[i][:3])
    assert _has_color(img, OUTLIER_COLOR[:3])
    clean = mpimg.imread(render_png(_update(outlier=False), tmp_path / "clean.png", CONFIG))
    assert not _has_color(clean, OUTLIER_COLOR[:3])


def test_render_png_reports_unwritable_path(tmp_path):
    with pytest.raises(InputError, match="cannot write"):
        render_png(_update(), tmp_path / "missing-dir" / "view.png", CONFIG)


def test_live_plot_sink_keeps_a_png_of_the_newest_update(tmp_path):
    import matplotlib.image as mpimg

    png = tmp_path / "live.png"
    sink = LivePlotSink(CONFIG, window=False, png_path=png, interval_s=0.05)
    try:
        for k in range(40):
            sink.on_update(_update(t=0.1 * k, shift=0.02 * k, outlier=False))
        sink.on_update(_update(t=5.0, shift=0.8, outlier=True))  # the last one must be shown
    finally:
        sink.close()
    assert sink.updates_received == 41 and 1 <= sink.updates_sent <= 41
    assert not sink.alive
    img = mpimg.imread(png)
    assert _has_color(img, OUTLIER_COLOR[:3])  # only the final update has an outlier
    assert not list(tmp_path.glob("*.tmp.png"))


def test_live_plot_sink_without_a_display_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("MPLBACKEND", "Agg")
    with pytest.raises(InputError, match="no interactive matplotlib backend"):
        LivePlotSink(CONFIG, window=True)
    with pytest.raises(InputError, match="window or a PNG"):
        LivePlotSink(CONFIG, window=False)


def test_live_plot_window_on_a_virtual_display(tmp_path, monkeypatch):
    """The interactive path (TkAgg window) on an X virtual framebuffer, where one is installed."""
    import os
    import shutil
    import subprocess

    import matplotlib.image as mpimg

    if shutil.which("Xvfb") is None:
        pytest.skip("Xvfb is not installed")
    pytest.importorskip("tkinter")
    read_fd, write_fd = os.pipe()
    xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write_fd), "-screen", "0", "1280x1024x24", "-nolisten", "tcp"],
                            pass_fds=(write_fd,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_fd)
    try:
        with os.fdopen(read_fd) as f:
            display = f.readline().strip()
        assert display, "Xvfb did not report a display"
        monkeypatch.setenv("DISPLAY", f":{display}")
        monkeypatch.setenv("MPLBACKEND", "TkAgg")
        png = tmp_path / "window.png"
        sink = LivePlotSink(CONFIG, window=True, hold=False, png_path=png, png_interval_s=0.2)
        try:
            assert sink.alive
            for k in range(10):
                sink.on_update(_update(t=0.1 * k, shift=0.01 * k, outlier=k == 9))
        finally:
            sink.close()
        assert not sink.alive
        assert _has_color(mpimg.imread(png), OUTLIER_COLOR[:3])
    finally:
        xvfb.terminate()
        xvfb.wait(10)


def test_snapshot_packing_round_trips_what_the_window_draws():
    import pickle

    from swarm_fg.core.events import GroundTruth
    from swarm_fg.viz.live_plot import _pack, _unpack

    u = _update()
    u = LiveUpdate(u.t, u.poses, u.covs, u.detections + ((3, Detection(1.5, 0.2, -2.0, None)),), u.outliers + (False,),
                   {1: GroundTruth(1.9, 1, 0.1, 0.2, 0.3)}, "ukf", {**u.status, "note": "x", "skip": [1, 2]})
    v = _unpack(pickle.loads(pickle.dumps(_pack(u))))
    assert (v.t, v.method, v.outliers, v.detections, v.truth) == (u.t, u.method, u.outliers, u.detections, u.truth)
    assert {r: tuple(p) for r, p in v.poses.items()} == {r: tuple(p) for r, p in u.poses.items()}
    assert all(np.array_equal(v.covs[r], u.covs[r]) for r in u.covs)
    assert v.status == {"latency_s": 0.004, "crc_errors": 1, "note": "x"}  # non-scalar figures are not sent
