"""A MuJoCo substitute for the paper's Env2, Unity ML-Agents' Banana Collector.

The Unity build the paper used cannot run headless on a CPU-only Linux machine,
so this module rebuilds the task with the same interface (appendix B, Sec. 4):

- **Observation**, 37 float32: 7 rays, each ``[yellow, blue, wall, nothing,
  distance]`` (a one-hot of what the ray hit first and the hit distance as a
  fraction of :data:`RAY_LENGTH`, 1 when nothing is hit), then the agent's
  velocity in its own frame ``[forward, left]`` as a fraction of its top speed.
  Rays point at :data:`RAY_ANGLES_DEG` from the heading, left to right, and
  are sphere casts of radius :data:`CAST_RADIUS` like Unity's, so that
  bananas between two rays are not lost at once.
- **Actions**, 4 discrete: 0 forward, 1 backward, 2 turn left, 3 turn right.
- **Reward**: +1 per yellow banana, -1 per blue banana touched. A touched
  banana respawns at a random free place, as in Unity, so the arena always
  holds the same number of each colour.
- **Episode**: 300 steps (Unity's limit), never terminated early; solved at an
  average return of 12 (the paper's target).
- **Seeds**: ``reset(seed=s)`` draws the agent's pose and the banana layout from
  the env's RNG, so the same seed gives the same layout, and (with the same
  actions) the same respawns.

MuJoCo holds the scene (a walled square arena, bananas on mocap bodies) and
answers the casts (:func:`mujoco.mj_multiRay`, with one geom group per object
class so a hit geom's group is its class). A sphere cast of radius ``r`` is a
ray cast against the geometry grown by ``r`` (exact for spheres and for the
walls' inner faces), so each object carries an invisible grown copy in a
ray-only geom group, next to its visible geom. The agent moves
kinematically, like Unity's rigidbody with drag: a forward/backward action
pushes along the heading, velocity decays by :data:`DRAG` per step and keeps
its world direction while the agent turns (so the "left" velocity is non-zero
after a turn), and walls stop motion into them. No physics step runs, which
keeps the env fast (see ``docs/envs.md`` for its measured steps/s).

Differences from Unity's task: a flat 20 m square arena without obstacles,
spheres for bananas, no other agents, and respawns drawn uniformly over the
arena.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np

from resilbench.envs.mujoco_render import apply_fast_render_settings

#: ray directions relative to the heading, degrees, counter-clockwise (left) positive; left to right
RAY_ANGLES_DEG = (70.0, 45.0, 20.0, 0.0, -20.0, -45.0, -70.0)
#: the one-hot classes of a ray, in observation order (then the distance)
RAY_CLASSES = ("yellow", "blue", "wall", "nothing")
#: rays see this far (m); farther hits count as "nothing"
RAY_LENGTH = 10.0
#: radius of the sphere swept along each ray (m); below AGENT_RADIUS, so a cast never starts inside a wall
CAST_RADIUS = 0.4
#: the arena is the square [-ARENA_HALF, ARENA_HALF]^2 (m), walled
ARENA_HALF = 10.0
AGENT_RADIUS = 0.5
BANANA_RADIUS = 0.4
#: velocity gained per forward/backward step (m/step) and kept per step
ACCEL, DRAG = 0.15, 0.7
#: top speed: the fixed point of v = DRAG * v + ACCEL
MAX_SPEED = ACCEL / (1.0 - DRAG)
TURN_DEG = 20.0
#: how many steps an episode lasts (Unity's limit)
EPISODE_STEPS = 300

FORWARD, BACKWARD, LEFT, RIGHT = range(4)

OBS_NAMES = tuple(f"ray{i}_{part}" for i in range(len(RAY_ANGLES_DEG)) for part in (*RAY_CLASSES, "distance")) + (
    "velocity_forward",
    "velocity_left",
)

# Geom groups: everything visible is in group 0; the grown, invisible copies
# that rays see are in one group per ray class.
_GROUP_VISIBLE, _GROUP_YELLOW, _GROUP_BLUE, _GROUP_WALL = 0, 3, 4, 5
_RAY_GROUPS = np.zeros(6, np.uint8)
_RAY_GROUPS[[_GROUP_YELLOW, _GROUP_BLUE, _GROUP_WALL]] = 1
_CLASS_OF_GROUP = {_GROUP_YELLOW: 0, _GROUP_BLUE: 1, _GROUP_WALL: 2}
# mj_ray skips fully transparent geoms, so the ray-only copies are almost
# transparent; rendering hides their groups anyway.
_RAY_RGBA = "0 0 0 0.01"
_NOTHING = 3
_HEIGHT = BANANA_RADIUS  # rays run parallel to the floor through the bananas' centres
# Where inactive bananas wait: below the floor, out of every ray's reach.
_PARKED = (0.0, 0.0, -50.0)


def arena_xml(n_yellow: int, n_blue: int) -> str:
    """The MJCF of the arena: floor, four walls, the agent and ``n_yellow + n_blue`` banana mocap bodies."""
    h, t, r = ARENA_HALF, 0.25, CAST_RADIUS

    def wall(dx: int, dy: int, face: float, look: str) -> str:
        # A box of half-thickness t on side (dx, dy) whose inner face is `face` from the centre.
        x, y = (face + t) * dx, (face + t) * dy
        sx, sy = (t, h + 2 * t) if dx else (h + 2 * t, t)
        return f'    <geom type="box" size="{sx} {sy} 0.5" pos="{x} {y} 0.5" {look} contype="0" conaffinity="0"/>'

    visible = f'group="{_GROUP_VISIBLE}" material="wall"'
    ray_only = f'group="{_GROUP_WALL}" rgba="{_RAY_RGBA}"'
    sides = ((1, 0), (-1, 0), (0, 1), (0, -1))
    walls = "\n".join(wall(dx, dy, face, look) for dx, dy in sides for face, look in ((h, visible), (h - r, ray_only)))
    bananas = "\n".join(
        f'    <body name="{colour}_{i}" mocap="true" pos="{_PARKED[0]} {_PARKED[1]} {_PARKED[2]}">'
        f'<geom type="sphere" size="{BANANA_RADIUS}" group="{_GROUP_VISIBLE}" material="{colour}" contype="0" conaffinity="0"/>'
        f'<geom type="sphere" size="{BANANA_RADIUS + r}" group="{group}" rgba="{_RAY_RGBA}" contype="0" conaffinity="0"/></body>'
        for colour, n, group in [("yellow", n_yellow, _GROUP_YELLOW), ("blue", n_blue, _GROUP_BLUE)]
        for i in range(n)
    )
    # The top camera's field of view just covers the walled arena from 30 m up.
    fovy = 2 * math.degrees(math.atan((h + 0.6) / 30.0))
    return f"""<mujoco model="banana_collector">
  <visual><global offwidth="480" offheight="480"/><headlight ambient="0.2 0.2 0.2" diffuse="0.2 0.2 0.2" specular="0 0 0"/></visual>
  <asset>
    <material name="floor" rgba="0.45 0.55 0.4 1"/>
    <material name="wall" rgba="0.35 0.3 0.25 1"/>
    <material name="yellow" rgba="1 0.85 0.1 1"/>
    <material name="blue" rgba="0.15 0.3 1 1"/>
    <material name="agent" rgba="0.25 0.25 0.3 1"/>
    <material name="nose" rgba="1 0.2 0.2 1"/>
  </asset>
  <worldbody>
    <light pos="0 0 30" dir="0 0 -1" directional="true" diffuse="0.6 0.6 0.6" ambient="0.3 0.3 0.3" specular="0.1 0.1 0.1"/>
    <camera name="top" pos="0 0 30" xyaxes="1 0 0 0 1 0" fovy="{fovy:.3f}"/>
    <geom name="floor" type="plane" size="{h + 1} {h + 1} 0.1" group="{_GROUP_VISIBLE}" material="floor" contype="0" conaffinity="0"/>
{walls}
    <body name="agent" mocap="true" pos="0 0 {_HEIGHT}">
      <geom type="cylinder" size="{AGENT_RADIUS} 0.3" group="{_GROUP_VISIBLE}" material="agent" contype="0" conaffinity="0"/>
      <geom type="box" size="0.2 0.08 0.05" pos="{AGENT_RADIUS} 0 0.3" group="{_GROUP_VISIBLE}" material="nose" contype="0" conaffinity="0"/>
    </body>
{bananas}
  </worldbody>
</mujoco>
"""


@dataclass
class Layout:
    """Where everything is: the agent's position (m) and heading (rad), and the bananas' positions.

    Pass one to ``reset(options={"layout": layout})`` to start from it; fewer
    bananas than the env holds leave the rest out of the episode (they never
    respawn), which tests use to set up a single banana.
    """

    agent: tuple[float, float]
    heading: float
    yellow: list[tuple[float, float]] = field(default_factory=list)
    blue: list[tuple[float, float]] = field(default_factory=list)


class BananaCollector(gym.Env):
    """Collect yellow bananas (+1), avoid blue ones (-1), from 7 rays and the agent's velocity."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, n_yellow: int = 15, n_blue: int = 10, render_mode: str | None = None) -> None:
        if n_yellow < 0 or n_blue < 0:
            raise ValueError(f"banana counts must be >= 0, got n_yellow={n_yellow}, n_blue={n_blue}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.n_yellow, self.n_blue = n_yellow, n_blue
        self.render_mode = render_mode
        self.model = mujoco.MjModel.from_xml_string(arena_xml(n_yellow, n_blue))
        self.data = mujoco.MjData(self.model)
        self._agent_body = self.model.body("agent").id
        # mocap index of each banana body, yellow first
        self._banana_mocap = np.array(
            [
                self.model.body_mocapid[self.model.body(f"{c}_{i}").id]
                for c, n in (("yellow", n_yellow), ("blue", n_blue))
                for i in range(n)
            ],
            dtype=int,
        )
        self._agent_mocap = self.model.body_mocapid[self._agent_body]
        self._is_yellow = np.arange(n_yellow + n_blue) < n_yellow
        # A hit geom's class is looked up through its group; index -1 (no hit) is "nothing".
        self._class_of_geom = np.full(self.model.ngeom + 1, _NOTHING, dtype=int)
        for g in range(self.model.ngeom):
            self._class_of_geom[g] = _CLASS_OF_GROUP.get(int(self.model.geom_group[g]), _NOTHING)
        self._ray_angles = np.radians(RAY_ANGLES_DEG)
        self._ray_vec = np.zeros((len(RAY_ANGLES_DEG), 3))
        self._ray_geom = np.zeros(len(RAY_ANGLES_DEG), np.int32)
        self._ray_dist = np.zeros(len(RAY_ANGLES_DEG))
        self._renderer: mujoco.Renderer | None = None
        self._scene_option: mujoco.MjvOption | None = None

        self.action_space = gym.spaces.Discrete(4)
        low = np.zeros(len(OBS_NAMES), np.float32)
        low[-2:] = -1.0
        self.observation_space = gym.spaces.Box(low, np.ones(len(OBS_NAMES), np.float32), dtype=np.float32)

        self._pos = np.zeros(2)
        self._vel = np.zeros(2)
        self._heading = 0.0
        self._bananas = np.zeros((n_yellow + n_blue, 2))
        self._active = np.zeros(n_yellow + n_blue, bool)
        self._collected = {"yellow": 0, "blue": 0}

    # -- episode ---------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode from a seeded random layout, or from ``options["layout"]`` (a :class:`Layout`)."""
        super().reset(seed=seed)
        layout = (options or {}).get("layout")
        if layout is None:
            self._random_layout()
        else:
            self._set_layout(layout)
        self._vel[:] = 0.0
        self._collected = {"yellow": 0, "blue": 0}
        self._sync_scene()
        return self._observe(), dict(self._collected)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        action = int(action)
        if not 0 <= action < 4:
            raise ValueError(f"action must be 0, 1, 2 or 3, got {action}")
        push = 0.0
        if action == FORWARD:
            push = ACCEL
        elif action == BACKWARD:
            push = -ACCEL
        elif action == LEFT:
            self._heading += math.radians(TURN_DEG)
        else:
            self._heading -= math.radians(TURN_DEG)
        self._heading = math.remainder(self._heading, 2 * math.pi)
        self._vel *= DRAG
        self._vel += push * np.array([math.cos(self._heading), math.sin(self._heading)])
        self._pos += self._vel
        # Walls: stop at them and lose the velocity that points into them.
        limit = ARENA_HALF - AGENT_RADIUS
        for axis in range(2):
            if abs(self._pos[axis]) > limit:
                self._pos[axis] = math.copysign(limit, self._pos[axis])
                self._vel[axis] = 0.0
        reward = self._collect()
        self._sync_scene()
        return self._observe(), reward, False, False, dict(self._collected)

    def _collect(self) -> float:
        """Reward for the bananas the agent now touches; they respawn elsewhere."""
        gap = np.hypot(*(self._bananas - self._pos).T)
        touched = np.flatnonzero(self._active & (gap < AGENT_RADIUS + BANANA_RADIUS))
        reward = 0.0
        for k in touched:
            if self._is_yellow[k]:
                reward += 1.0
                self._collected["yellow"] += 1
            else:
                reward -= 1.0
                self._collected["blue"] += 1
            self._bananas[k] = self._free_spot(clear_of=np.delete(np.arange(len(self._bananas)), k))
        return reward

    # -- layouts ---------------------------------------------------------------

    def _random_layout(self) -> None:
        margin = AGENT_RADIUS + 0.5
        self._pos[:] = self.np_random.uniform(-ARENA_HALF + margin, ARENA_HALF - margin, size=2)
        self._heading = float(self.np_random.uniform(-math.pi, math.pi))
        self._active[:] = True
        for k in range(len(self._bananas)):
            self._bananas[k] = self._free_spot(clear_of=np.arange(k))

    def _free_spot(self, clear_of: np.ndarray) -> np.ndarray:
        """A random banana position away from the agent and from the active bananas ``clear_of``."""
        lim = ARENA_HALF - BANANA_RADIUS - 0.1
        others = self._bananas[clear_of[self._active[clear_of]]]
        for _ in range(1000):
            spot = self.np_random.uniform(-lim, lim, size=2)
            # Not within a step's reach of the agent, so a respawn is never collected at once.
            if np.hypot(*(spot - self._pos)) > AGENT_RADIUS + BANANA_RADIUS + 1.0 and np.all(
                np.hypot(*(others - spot).T) > 2 * BANANA_RADIUS + 0.2
            ):
                return spot
        raise RuntimeError("no free place for a banana: the arena is too crowded")

    def _set_layout(self, layout: Layout) -> None:
        if len(layout.yellow) > self.n_yellow or len(layout.blue) > self.n_blue:
            raise ValueError(
                f"layout has {len(layout.yellow)} yellow and {len(layout.blue)} blue bananas; "
                f"this env holds at most {self.n_yellow} and {self.n_blue}"
            )
        self._pos[:] = layout.agent
        self._heading = float(layout.heading)
        self._active[:] = False
        self._bananas[:] = _PARKED[:2]
        for offset, spots in ((0, layout.yellow), (self.n_yellow, layout.blue)):
            for i, spot in enumerate(spots):
                self._bananas[offset + i] = spot
                self._active[offset + i] = True

    @property
    def layout(self) -> Layout:
        """The current positions (a copy)."""
        yellow = [
            tuple(map(float, p))
            for p, a in zip(self._bananas[: self.n_yellow], self._active[: self.n_yellow], strict=True)
            if a
        ]
        blue = [
            tuple(map(float, p))
            for p, a in zip(self._bananas[self.n_yellow :], self._active[self.n_yellow :], strict=True)
            if a
        ]
        return Layout(agent=(float(self._pos[0]), float(self._pos[1])), heading=self._heading, yellow=yellow, blue=blue)

    # -- perception ------------------------------------------------------------

    def _sync_scene(self) -> None:
        """Write the agent's pose and the bananas' positions into MuJoCo and update geom poses."""
        d = self.data
        d.mocap_pos[self._agent_mocap] = (self._pos[0], self._pos[1], _HEIGHT)
        half = self._heading / 2
        d.mocap_quat[self._agent_mocap] = (math.cos(half), 0.0, 0.0, math.sin(half))
        d.mocap_pos[self._banana_mocap, :2] = self._bananas
        d.mocap_pos[self._banana_mocap, 2] = np.where(self._active, _HEIGHT, _PARKED[2])
        mujoco.mj_kinematics(self.model, d)

    def _observe(self) -> np.ndarray:
        angles = self._heading + self._ray_angles
        self._ray_vec[:, 0] = np.cos(angles)
        self._ray_vec[:, 1] = np.sin(angles)
        origin = np.array([self._pos[0], self._pos[1], _HEIGHT])
        mujoco.mj_multiRay(
            self.model,
            self.data,
            origin,
            self._ray_vec.ravel(),
            _RAY_GROUPS,
            1,
            self._agent_body,
            self._ray_geom,
            self._ray_dist,
            None,
            len(RAY_ANGLES_DEG),
            RAY_LENGTH,
        )
        # The cutoff only prunes by bounding volume: hits beyond RAY_LENGTH still come back.
        seen = (self._ray_geom >= 0) & (self._ray_dist <= RAY_LENGTH)
        classes = np.where(seen, self._class_of_geom[self._ray_geom], _NOTHING)
        rays = np.zeros((len(RAY_ANGLES_DEG), len(RAY_CLASSES) + 1), np.float32)
        rays[np.arange(len(classes)), classes] = 1.0
        rays[:, -1] = np.where(seen, self._ray_dist / RAY_LENGTH, 1.0)
        cos, sin = math.cos(self._heading), math.sin(self._heading)
        forward = (self._vel[0] * cos + self._vel[1] * sin) / MAX_SPEED
        left = (-self._vel[0] * sin + self._vel[1] * cos) / MAX_SPEED
        return np.concatenate([rays.ravel(), np.array([forward, left], np.float32)]).clip(-1.0, 1.0)

    # -- rendering -------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """A top-down (480, 480, 3) RGB view of the arena (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            apply_fast_render_settings(self.model)
            self._renderer = mujoco.Renderer(self.model, 480, 480)
            self._scene_option = mujoco.MjvOption()
            self._scene_option.geomgroup[:] = 0
            self._scene_option.geomgroup[_GROUP_VISIBLE] = 1  # hide the grown copies that rays see
        # Steps only run mj_kinematics, which leaves cameras and lights where they were.
        mujoco.mj_camlight(self.model, self.data)
        self._renderer.update_scene(self.data, camera="top", scene_option=self._scene_option)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def make(
    n_yellow: int = 15, n_blue: int = 10, max_episode_steps: int = EPISODE_STEPS, render_mode: str | None = None
) -> gym.Env:
    """The banana collector with its 300-step time limit."""
    return gym.wrappers.TimeLimit(BananaCollector(n_yellow, n_blue, render_mode=render_mode), max_episode_steps)
