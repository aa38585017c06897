"""The headless simulator as a Gymnasium environment, ``rover/SearchAndSampleReturn-v0``.

``import rover.sim.env`` registers it; ``gymnasium.make("rover/SearchAndSampleReturn-v0")`` then
gives :class:`SearchAndSampleReturnEnv` (``pip install -e '.[gym]'``). Each step sends one
command to :class:`~rover.sim.simulator.RoverSim` as the wire would (a ``data`` or ``pickup``
event) and advances one frame (``frame_dt``, 0.04 s simulated).

Observation, a dict:
    ``image``: the camera frame, (160, 320, 3) uint8 RGB, as rendered (before the wire's JPEG).
    ``telemetry``: float32 values in :data:`TELEMETRY_FIELDS` order: speed as telemetry reports it
    [m/s], x and y [m], yaw, pitch and roll [deg, 0..360], the throttle, brake and steer in effect,
    near_sample and picking_up (0 or 1), samples collected, simulated time [s].

Action, a float32 Box in [-1, 1]^4: throttle (as is), brake ((a + 1) / 2, so -1 is none and 1 is
full), steer (x 15 deg, positive left) and pickup (> 0 asks for one). A pickup the simulator would
freeze on (not near a sample, moving, or already picking up) is not sent unless
``guard_pickup=False``; the real simulator freezes the rover for good then, and the episode ends.

Reward, per step: the map is the controller's own, built by the env with the controller's
perception (:class:`rover.perception.Perceiver` and :class:`WorldMap`, the config's perception and
mapping sections) from each frame at the true pose, and scored against the world's ground truth:

    + CELL_REWARD x (ground-truth navigable cells newly mapped navigable)
    - CELL_REWARD x (cells newly mapped navigable that are not)
    + SAMPLE_REWARD per sample collected, + HOME_REWARD once all are collected and the rover stopped home
    - TIME_PENALTY every step, - STUCK_PENALTY every step of a stuck span longer than STUCK_GRACE_S
      (a span as ``rover mission`` counts one: asking to move without moving 0.1 m or turning 10 deg)

The episode terminates when every sample is home (as ``rover mission`` ends) or the rover is
frozen by a pickup, and is truncated at ``max_time`` simulated seconds. ``reset(seed=...)`` fixes
the rover's yaw and the six samples drawn; the world is the env's (``world_seed`` for a generated
one, or ``unity=True`` for the Unity world from ``map_path``/``heights_path``/``spawns_path``,
defaulting as ``rover bench`` finds them). ``render()`` (``render_mode="rgb_array"``) gives the
camera beside the map against the ground truth, as ``rover mission``'s map.png draws it.
"""

from __future__ import annotations

import math

import cv2
import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rover.config import Config, load_config
from rover.perception import IMAGE_HEIGHT, IMAGE_WIDTH, Perceiver, Pose, WorldMap
from rover.sim.dynamics import reported_speed
from rover.sim.mission import HOME_RADIUS, MissionOptions, MissionTracker, build_world, map_comparison
from rover.sim.simulator import RoverSim

ENV_ID = "rover/SearchAndSampleReturn-v0"
TELEMETRY_FIELDS = ("speed", "x", "y", "yaw", "pitch", "roll", "throttle", "brake", "steer", "near_sample",
                    "picking_up", "samples_collected", "time")
MAX_STEER = 15.0  # [deg] the simulator's steering limit
CELL_REWARD = 0.1  # per 1 m cell newly mapped (the Unity world has 1993 navigable cells)
SAMPLE_REWARD = 10.0
HOME_REWARD = 20.0
TIME_PENALTY = 0.001  # per step (0.025 per simulated second at 0.04 s a frame)
STUCK_PENALTY = 0.01  # per step stuck longer than STUCK_GRACE_S
STUCK_GRACE_S = 1.0  # [s]
_TELEMETRY_LOW = np.array([-10, 0, 0, 0, 0, 0, -1, 0, -MAX_STEER, 0, 0, 0, 0], np.float32)
_TELEMETRY_HIGH = np.array([10, 200, 200, 360, 360, 360, 1, 1, MAX_STEER, 1, 1, 64, 0], np.float32)  # time: set


class SearchAndSampleReturnEnv(gym.Env):
    """The rover in the headless simulator; see the module docstring for spaces and reward."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(self, world_seed: int = 0, unity: bool = False, map_path: str | None = None,
                 heights_path: str | None = None, spawns_path: str | None = None, config: Config | None = None,
                 max_time: float = 900.0, frame_dt: float = 0.04, guard_pickup: bool = True,
                 render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, got {render_mode!r}")
        if max_time <= 0:
            raise ValueError(f"max_time must be positive, got {max_time}")
        if unity:
            from rover.sim.bench import data_defaults

            defaults = data_defaults()
            map_path = map_path or str(defaults["map_path"])
            heights_path = heights_path or str(defaults["heights_path"])
            spawns_path = spawns_path or str(defaults["spawns_path"])
        self.world = build_world(MissionOptions(world_seed=world_seed, map_path=map_path, heights_path=heights_path,
                                                spawns_path=spawns_path))
        self.config = config or load_config()
        self.max_time = max_time
        self.guard_pickup = guard_pickup
        self.render_mode = render_mode
        self.sim = RoverSim(self.world, frame_dt=frame_dt, encode_camera=False)  # the env reads frames, not JPEGs
        self.perceiver = Perceiver(self.config.perception, self.config.mapping)
        self.truth = np.where(self.world.ground_truth > 0, 255, 0).astype(np.uint8)
        self.truth_cells = max(cv2.countNonZero(self.truth), 1)
        self.telemetry_high = _TELEMETRY_HIGH.copy()
        self.telemetry_high[TELEMETRY_FIELDS.index("time")] = max_time + 1.0
        self.observation_space = spaces.Dict({
            "image": spaces.Box(0, 255, (IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8),
            "telemetry": spaces.Box(_TELEMETRY_LOW, self.telemetry_high, dtype=np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.worldmap: WorldMap | None = None

    # -- Gymnasium API --------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        sim_seed = seed if seed is not None else int(self.np_random.integers(0, 2 ** 31 - 1))
        self.sim.reset(seed=sim_seed)
        self.worldmap = WorldMap(self.config.mapping.world_size, self.config.mapping)
        self.tracker = MissionTracker(start=self.world.start)
        self.good_cells = self.bad_cells = 0
        self.refused_pickups = 0
        self._map_frame(self.sim.last_frame)
        return self._observation(), self._info()

    def step(self, action):
        action = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
        sim = self.sim
        collected_before = self._collected()
        if action[3] > 0 and (not self.guard_pickup or self._pickup_safe()):
            sim.step("pickup", {})
        else:
            if action[3] > 0:
                self.refused_pickups += 1
            sim.step("data", {"throttle": f"{action[0]:.4f}", "brake": f"{(action[1] + 1.0) / 2.0:.4f}",
                              "steering_angle": f"{action[2] * MAX_STEER:.4f}"})
        info = sim.info()
        self.tracker.update(info)
        good, bad = self.good_cells, self.bad_cells
        self._map_frame(sim.last_frame)
        collected = self._collected()
        home = collected == sim.samples_total and self._at_home()
        frozen = sim.pickup is not None and sim.pickup.objective is None
        reward = (CELL_REWARD * ((self.good_cells - good) - (self.bad_cells - bad))
                  + SAMPLE_REWARD * (collected - collected_before) + HOME_REWARD * home - TIME_PENALTY)
        if self.tracker.stuck_since is not None and sim.time - self.tracker.stuck_since > STUCK_GRACE_S:
            reward -= STUCK_PENALTY
        terminated = home or frozen
        truncated = not terminated and sim.time >= self.max_time - 1e-9
        return self._observation(), float(reward), terminated, truncated, self._info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        panel = map_comparison(self.worldmap.image(), self.world.ground_truth, scale=1)
        panel = cv2.resize(panel, (IMAGE_HEIGHT, IMAGE_HEIGHT), interpolation=cv2.INTER_NEAREST)
        return np.hstack([self.sim.last_frame, panel])

    # -- internals --------------------------------------------------------------------------------------
    def _map_frame(self, frame: np.ndarray) -> None:
        """The controller's perception on this frame at the true pose, into the env's map."""
        body = self.sim.body
        self.worldmap.add(self.perceiver.perceive(frame, Pose(body.x, body.z, body.yaw % 360.0,
                                                              body.pitch % 360.0, body.roll % 360.0)))
        _, navigable = self.worldmap.image_with_navigable()  # kept up to date by add(): no whole-map compare
        self.good_cells = cv2.countNonZero(cv2.bitwise_and(navigable, self.truth))
        self.bad_cells = cv2.countNonZero(navigable) - self.good_cells

    def _collected(self) -> int:
        return sum(sample.stage == "collected" for sample in self.sim.samples)

    def _at_home(self) -> bool:
        body = self.sim.body
        return math.dist((body.x, body.z), self.world.start) <= HOME_RADIUS and body.horizontal_speed < 0.01

    def _pickup_safe(self) -> bool:
        sim = self.sim
        return sim.near_sample and reported_speed(sim.body, sim.params) == 0.0 and sim.pickup is None

    def _observation(self) -> dict:
        sim, body, applied = self.sim, self.sim.body, self.sim.applied
        speed = 0.0 if sim.pickup is not None else reported_speed(body, sim.params)
        values = (speed, body.x, body.z, body.yaw % 360.0, body.pitch % 360.0, body.roll % 360.0,
                  applied.throttle, applied.brake, applied.steer, sim.near_sample, sim.picking_up,
                  self._collected(), sim.time)
        telemetry = np.clip(np.array(values, np.float32), _TELEMETRY_LOW, self.telemetry_high)
        return {"image": sim.last_frame.copy(), "telemetry": telemetry}  # a copy: frames are reused

    def _info(self) -> dict:
        mapped = self.good_cells + self.bad_cells
        return {"time": self.sim.time, "samples_collected": self._collected(),
                "samples_total": self.sim.samples_total,
                "mapped_pct": 100.0 * self.good_cells / self.truth_cells,
                "fidelity_pct": 100.0 * self.good_cells / mapped if mapped else 0.0,
                "max_stuck_s": self.tracker.max_stuck_s, "refused_pickups": self.refused_pickups,
                "dropped_commands": self.sim.dropped_commands}


if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="rover.sim.env:SearchAndSampleReturnEnv")
