"""The map window and saving from other threads (issue: ``rosservice call
/data_handle/save_map`` with the window open killed the mapper 30-60 s later: "main
thread is not in main loop", ``Tcl_AsyncDelete``, exit -6).

The map's PNG is drawn off screen (viz.offscreen_figure), never on a pyplot figure, so
no Tk object belongs to the service thread.  This runs the node's own MapWindow on a
TkAgg display under Xvfb, saves the map (map file, PNG, map_server export) from another
thread several times, then lets the window run with the garbage collector forced in the
main thread, which is what made Tk abort 30-60 s later - at once here.  The same with the
PNG drawn on a pyplot figure (the old way) must die, or the test proves nothing.
Skipped without xvfb-run.  No ROS master: the window's robot is a stand-in."""
import os
import shutil
import subprocess
import sys
import textwrap

import pytest

CHILD = textwrap.dedent('''
    import gc, math, sys, threading, time, types
    import numpy as np
    old_way = sys.argv[1] == "old"
    folder = sys.argv[2]
    import ndt2d_mapping.nodes.map_window as map_window
    import rospy
    for name in ("loginfo", "logwarn"):                 # no master: the window's log lines to stdout
        setattr(map_window.rospy, name, lambda text, *a, **k: print(text, flush=True))
    from ndt2d_mapping import viz
    from ndt2d_mapping.laser_poses import FixedSource
    from ndt2d_mapping.presets import load_preset
    from ndt2d_mapping.scan import ScanData
    from ndt2d_mapping.session import Session
    if old_way:     # the PNG drawn as before: a pyplot (Tk) figure made in the saving thread
        init = viz.MapFigure.__init__
        def pyplot_figure(self, *args, **kwargs):
            kwargs["offscreen"] = False
            init(self, *args, **kwargs)
        viz.MapFigure.__init__ = pyplot_figure
    config = load_preset("known_poses")
    session = Session(config, "map")
    angles = -math.pi + np.arange(360) * (2 * math.pi / 360)
    ranges = np.minimum(np.where(np.abs(np.cos(angles)) > 1e-9, 3.0 / np.abs(np.cos(angles)), 1e9),
                        np.where(np.abs(np.sin(angles)) > 1e-9, 3.0 / np.abs(np.sin(angles)), 1e9))
    for k in range(5):
        session.process(ScanData(1.0 + k, ranges, angles[0], angles[-1], angles[1] - angles[0], range_min=0.1,
                                 range_max=30.0, frame_id="laser"), FixedSource((0.0, 0.0, 0.0)))
    lock = threading.Lock()
    robot = types.SimpleNamespace(config=config.__class__(**{**config.__dict__, "node": config.node.__class__(
        **{**config.node.__dict__, "show_window": True, "window_rate": 20.0})}), session=session, lock=lock,
        save_path=folder + "/map.yaml")
    def save(path=None):
        with lock:
            return session.save(path or robot.save_path)
    robot.save = save
    window = map_window.MapWindow(robot)
    print("backend", window.backend, flush=True)
    assert window.backend == "TkAgg", window.backend
    def saves():                                        # as the service thread does on ~save_map
        for k in range(1 if old_way else 3):
            save(folder + "/map{}.yaml".format(k))
    saver = threading.Thread(target=saves)
    saver.start()
    while saver.is_alive():
        window.step()
    saver.join()
    started = time.monotonic()
    while time.monotonic() - started < 4.0:           # the window goes on; the collector runs in its thread
        window.step()
        gc.collect()
    print("alive", flush=True)
''')


def run_child(mode, folder):
    env = dict(os.environ)
    env.pop("DISPLAY", None)
    return subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", sys.executable, "-c", CHILD, mode,
                           str(folder)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, timeout=240,
                          universal_newlines=True)


@pytest.fixture
def display():
    if shutil.which("xvfb-run") is None:
        pytest.skip("needs xvfb-run (apt-get install xvfb) for a TkAgg display")
    pytest.importorskip("tkinter")
    pytest.importorskip("rospy")          # the node's window module logs with rospy


def test_saving_from_another_thread_with_the_window_open(display, tmp_path):
    done = run_child("new", tmp_path)
    assert "backend TkAgg" in done.stdout, done.stdout[-3000:]
    assert done.returncode == 0 and "alive" in done.stdout, done.stdout[-3000:]
    assert "main thread is not in main loop" not in done.stdout and "Tcl_AsyncDelete" not in done.stdout
    for k in range(3):
        for suffix in (".yaml", ".png", "_occupancy.pgm"):
            assert (tmp_path / "map{}{}".format(k, suffix)).is_file()


def test_the_old_way_dies(display, tmp_path):
    """The control: the PNG on a pyplot figure made in the saving thread, as before."""
    done = run_child("old", tmp_path)
    assert "backend TkAgg" in done.stdout, done.stdout[-3000:]
    assert done.returncode != 0 and "alive" not in done.stdout, done.stdout[-3000:]
    assert "main thread is not in main loop" in done.stdout or "Tcl_AsyncDelete" in done.stdout, done.stdout[-3000:]
