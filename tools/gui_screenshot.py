#!/usr/bin/env python3
"""Screenshot of the simulator's PyBullet window (gui: true) for the docs: drives a
world's route for a while in-process, then grabs the window.  Without a display it runs
itself under xvfb-run (Debian: apt-get install xvfb; Mesa's software OpenGL draws).

    python tools/gui_screenshot.py --world rooms --seconds 20 --camera follow -o docs/figures/gui_follow.png
"""
import argparse
import os
import shutil
import subprocess
import sys
import time

WINDOW = (1024, 768)       # PyBullet's window, at the top left of the X screen


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--world", default="rooms")
    p.add_argument("--seconds", type=float, default=20.0, help="sim time driven along the route first")
    p.add_argument("--camera", choices=("follow", "top"), default="follow")
    p.add_argument("-o", "--output", required=True)
    args = p.parse_args()
    if not os.environ.get("DISPLAY"):
        if shutil.which("xvfb-run") is None:
            print("gui_screenshot: no DISPLAY and no xvfb-run (apt-get install xvfb)", file=sys.stderr)
            return 2
        return subprocess.call(["xvfb-run", "-a", "-s", "-screen 0 {}x{}x24".format(WINDOW[0] + 256, WINDOW[1] + 32),
                                sys.executable] + sys.argv)
    from PIL import ImageGrab

    from ndt2d_mapping.route import RouteFollower, load_route
    from ndt2d_mapping.sim.config import simulator_config_from_dict
    from ndt2d_mapping.sim.robot_description import process_xacro
    from ndt2d_mapping.sim.simulation import Simulation
    from ndt2d_mapping.sim.worlds import resolve_world

    world, spawn = resolve_world(args.world)
    _, waypoints = load_route(args.world)
    config = simulator_config_from_dict({"gui": True, "real_time_factor": 0.0, "gui_view": {"camera": args.camera}})
    with Simulation(world, process_xacro(), config, spawn=spawn) as sim:
        follower = RouteFollower(waypoints)
        for step in range(int(args.seconds * config.physics_rate)):
            sim.step()
            if step % 12 == 0:
                sim.set_command(*follower.command(sim.time, sim.true_pose()))
        sim.set_command(0.0, 0.0)
        end = time.monotonic() + 1.5          # a little more in real time: the window draws its frames
        while time.monotonic() < end:
            sim.step()
            time.sleep(1.0 / config.physics_rate)
        image = ImageGrab.grab(xdisplay=os.environ["DISPLAY"]).crop((0, 0) + WINDOW)
    image.convert("RGB").quantize(colors=96).save(args.output, optimize=True)   # a small PNG
    print("wrote {} ({}, {} camera, after {:.0f} s of the route)".format(args.output, args.world, args.camera,
                                                                         args.seconds))
    return 0


if __name__ == "__main__":
    sys.exit(main())
