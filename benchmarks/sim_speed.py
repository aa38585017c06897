"""How fast the headless simulator runs: render time per frame, and whole missions against real time.

    python benchmarks/sim_speed.py [--mission-time 120] [--world-seed 0] [--seed 0]

Prints, for the generated world: camera render time (median and 90th percentile over 500
frames of the level start pose), a full RoverSim.step (physics + render + JPEG + telemetry),
the render again along those steps' poses (pitched and rolled: the warp included), two missions of
``--mission-time`` simulated seconds, controller included: in-process (no sockets) and the
real thing (``rover drive`` in its own process over the socket). "x real time" is simulated
seconds per wall second. The machine's other load shows in the figures; run it on a quiet machine.
"""

from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

import cv2
import numpy as np

from rover.sim.camera import camera_pose
from rover.sim.mission import MissionOptions, build_world, run_mission
from rover.sim.simulator import RoverSim
from rover.sim.world import generate_world


def time_calls(function, count: int) -> tuple[np.ndarray, float]:
    """Wall milliseconds per call, and mean CPU milliseconds of this process per call."""
    times = np.empty(count)
    cpu_start = time.process_time()
    for i in range(count):
        start = time.perf_counter()
        function(i)
        times[i] = time.perf_counter() - start
    return times * 1000.0, (time.process_time() - cpu_start) * 1000.0 / count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission-time", type=float, default=120.0, help="simulated seconds per mission")
    parser.add_argument("--world-seed", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as rover mission and rover sim run it
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
    world = generate_world(args.world_seed)
    sim = RoverSim(world)
    sim.reset(seed=args.seed)
    pose = camera_pose(sim.body, sim.params)
    samples = np.array([(s.x, s.z, s.size) for s in sim.samples])
    render, render_cpu = time_calls(lambda i: sim.renderer.render(pose, samples), 500)
    print(f"render: median {np.median(render):.2f} ms, p90 {np.percentile(render, 90):.2f} ms wall, "
          f"{render_cpu:.2f} ms CPU per frame")
    command = {"throttle": "0.5", "brake": "0", "steering_angle": "5", "inset_image1": "", "inset_image2": ""}
    poses = []

    def step(_):
        sim.step("data", command)
        poses.append(camera_pose(sim.body, sim.params))

    step_times, step_cpu = time_calls(step, 500)
    print(f"RoverSim.step (2 physics steps + render + JPEG + telemetry): median {np.median(step_times):.2f} ms wall, "
          f"{step_cpu:.2f} ms CPU")
    driven, driven_cpu = time_calls(lambda i: sim.renderer.render(poses[i], samples), len(poses))
    print(f"render along those steps' poses (pitch and roll: warped): median {np.median(driven):.2f} ms, "
          f"p90 {np.percentile(driven, 90):.2f} ms wall, {driven_cpu:.2f} ms CPU per frame")
    for in_process in (True, False):
        with tempfile.TemporaryDirectory() as out:
            options = MissionOptions(seed=args.seed, world_seed=args.world_seed, max_time=args.mission_time,
                                     out_dir=out, video=False, in_process=in_process, progress=False)
            build_world(options)  # cached: the CPU figures below are the mission's, not world generation's
            cpu_start = time.process_time()
            children_start = resource.getrusage(resource.RUSAGE_CHILDREN)
            report = run_mission(options)
        own_cpu = time.process_time() - cpu_start
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        drive_cpu = (children.ru_utime - children_start.ru_utime) + (children.ru_stime - children_start.ru_stime)
        label = "in-process controller" if in_process else "rover drive over the socket"
        sim_time = report["sim_time_s"]
        print(f"mission, {label}: {sim_time:.0f} s simulated in {report['wall_time_s']:.1f} s wall "
              f"= {sim_time / report['wall_time_s']:.1f}x real time ({report['frames']} frames, "
              f"{1000 * report['wall_time_s'] / report['frames']:.2f} ms per exchange)")
        busiest = max(own_cpu, drive_cpu)  # two processes can overlap on two cores; one cannot
        frames = report["frames"]
        print(f"  CPU: simulator process {own_cpu:.1f} s ({1000 * own_cpu / frames:.2f} ms per frame), rover drive "
              f"process {drive_cpu:.1f} s ({1000 * drive_cpu / frames:.2f} ms per frame) "
              f"-> {sim_time / busiest:.1f}x real time if the busiest process had a core to itself")


if __name__ == "__main__":
    main()
