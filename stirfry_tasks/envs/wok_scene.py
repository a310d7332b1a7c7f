"""The wok scene every stirfry task shares (`WokSceneEnv`): two Franka Pandas on a table, the left holding a
wok, the right a spatula, semi-fluid content in the wok, the top camera, the spatula-wok contact force, spill
accounting and the cooking-quality measures. A task is a short subclass (ManiSkill's pattern of scene builders
under short task files) that adds its objects, its episode state, its success and reward, and registers
itself with its episode length.

Hooks a task fills in, in the order they run:
  `_load_task_scene(options)`        objects of its own (after the table and the content)
  `_init_task_state(env_idx, options)` its per-episode buffers, at every (partial) reset
  `_track_task(state, fresh, step)`  its per-control-step bookkeeping, after the shared spill and heat tracking
  `_spilled_now(state)`              which particles count as spilled now (default: out of the wok)
  `evaluate()`                       `scene_info(state)` and its success / fail
  `compute_dense_reward(...)`

Episode success is the same rule in every task: the task's condition holds at the episode's last step, having
been reached and held, as a cook's dish is (`spec.SUCCESS_RULE`). So `terminated` is only ever the task's
`fail` (the goal became unreachable, e.g. content spilled); a success does not end an episode, the time limit
does.
"""

from __future__ import annotations

import dataclasses
from numbers import Integral
from typing import Tuple

import gymnasium as gym
import numpy as np
import sapien
import torch

from mani_skill.agents.multi_agent import MultiAgent
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.building.ground import build_ground
from mani_skill.utils.structs.types import GPUMemoryConfig, SceneConfig, SimConfig

from ..agents import LEFT_BASE, LEFT_REST_QPOS, RIGHT_BASE, RIGHT_REST_QPOS, WOK, WOK_REST_POSITION, PandaSpatula, PandaWok
from ..contact import BoxSet, boxes_may_touch
from ..content import CONTENT_TYPES, ContentParams, Particles
from ..portions import bowl_pack
from ..render_meshes import keep_renderer, skip_brdf_table
from ..poses import pose_to_xyzrpy, pose_to_xyzrpy_np, world_to_root_action, world_to_root_action_np
from ..spec import CAMERA_SIZE, CONTROL_FREQ, DEFAULT_CONTROL_MODE, ENV_STATE_NAMES, QUALITY_KEYS, SIM_FREQ

TOP_CAMERA_EYE = (0.50, 0.0, 1.30)  # the paper's camera, looking straight down
BOX_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])  # rows of an AABB's (2, 3) [min; max]
POSE_MODES = ("pd_ee_pose", "pd_ee_pose_compliant")  # 12-D world-frame tool poses
CONTROL_MODES = (*POSE_MODES, "pd_joint_pos")
TABLE_HALF_SIZE = (0.7, 0.8, 0.02)  # [m] a 1.4 x 1.6 m kitchen table, top at z = 0
TABLE_CENTRE_X = 0.3
TABLE_POSE = sapien.Pose([TABLE_CENTRE_X, 0, -TABLE_HALF_SIZE[2]])  # the top at z = 0


class WokSceneEnv(BaseEnv):
    """The shared wok scene (module docstring); not a task by itself. See `StirFryEnv` and `WokServeEnv`."""

    TASK_ID = "WokScene"  # each task's registered id, for its error messages
    ACTION_LAYOUT = "[wok arm | spatula arm]"  # what the action holds, for its error message
    REST_QPOS = (LEFT_REST_QPOS, RIGHT_REST_QPOS)  # the arms' postures at reset
    SUPPORTED_ROBOTS = [("panda_wok", "panda_spatula")]
    SUPPORTED_REWARD_MODES = ("normalized_dense", "dense", "sparse", "none")
    agent: MultiAgent[Tuple[PandaWok, PandaSpatula]]
    _top_in_flight: "TopPicture | None" = None  # the top camera's picture being rendered (start_top_image)

    def __init__(self, *args, robot_uids=("panda_wok", "panda_spatula"), content: str = "rice",
                 num_particles: int = 200, robot_init_qpos_noise: float = 0.0, settle_steps: int = 60,
                 top_camera_size: int = CAMERA_SIZE, lighting_randomization: float = 0.0,
                 spatula_stiffness: float | None = None, task_checks: tuple = (), **kwargs):
        """`task_checks`: the task's own (name, value, ok, rule) argument checks, reported like the scene's."""
        if content != "random" and content not in CONTENT_TYPES:
            raise ValueError(f"content={content!r}: choose one of {sorted(CONTENT_TYPES)} or 'random'")
        if not 1 <= num_particles <= 5000:
            raise ValueError(f"num_particles={num_particles} must be in 1..5000 (default 200; 50-1000 is typical)")
        checks = (("top_camera_size", top_camera_size, isinstance(top_camera_size, Integral) and 16 <= top_camera_size <= 1024,
                   f"an integer number of pixels in 16..1024 (default {CAMERA_SIZE})"),
                  *task_checks,
                  ("robot_init_qpos_noise", robot_init_qpos_noise, 0.0 <= robot_init_qpos_noise <= 0.5,
                   "in [0, 0.5] rad (default 0)"),
                  ("settle_steps", settle_steps, isinstance(settle_steps, Integral) and settle_steps >= 0,
                   "an integer >= 0 (default 60)"),
                  ("spatula_stiffness", spatula_stiffness, spatula_stiffness is None or spatula_stiffness > 0,
                   f"a joint stiffness > 0 [N m/rad] for control_mode='pd_ee_pose_compliant' (default "
                   f"{PandaSpatula.compliant_stiffness:g})"))
        for name, value, ok, rule in checks:
            if not ok:
                raise ValueError(f"{self.TASK_ID}: {name}={value!r} must be {rule}")
        self.content_choice = content
        self.num_particles = num_particles
        self.robot_init_qpos_noise = robot_init_qpos_noise
        self.settle_steps = settle_steps
        self.top_camera_size = top_camera_size
        if not 0.0 <= lighting_randomization < 1.0:
            raise ValueError(f"lighting_randomization={lighting_randomization} must be in [0, 1)")
        self.lighting_randomization = lighting_randomization
        self.spatula_stiffness = spatula_stiffness
        if kwargs.get("control_mode") is None:  # ManiSkill's tools pass None for "the default"
            kwargs["control_mode"] = DEFAULT_CONTROL_MODE
        if kwargs["control_mode"] not in CONTROL_MODES:
            raise ValueError(f"{self.TASK_ID}: control_mode={kwargs['control_mode']!r} must be one of {list(CONTROL_MODES)} "
                             f"(default {DEFAULT_CONTROL_MODE}: 12-D tool poses with a spatula arm that yields to "
                             "contact; pd_ee_pose: the same with a stiff arm)")
        if spatula_stiffness is not None and kwargs["control_mode"] != "pd_ee_pose_compliant":
            raise ValueError(f"{self.TASK_ID}: spatula_stiffness={spatula_stiffness!r} sets the compliant spatula arm, which "
                             f"control_mode={kwargs['control_mode']!r} does not have; drop it, or use "
                             "control_mode='pd_ee_pose_compliant' (the default)")
        kwargs.setdefault("enhanced_determinism", True)  # unseeded resets draw from the seeded episode RNG too
        if kwargs.get("num_envs", 1) == 1:
            kwargs.setdefault("reconfiguration_freq", 1)  # resample particle radius/friction every episode
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        self._set_flat_action_space()

    # ------------------------------------------------------------------ registration
    # gym.make sets `spec`; RecordEpisode stores its id in every trajectory file, and ManiSkill's tools
    # (replay_trajectory) make the env from that id in a fresh process. The id "stirfry_tasks:<task>"
    # makes gymnasium import this suite (which registers the task) before it looks the task up.
    @property
    def spec(self) -> gym.envs.registration.EnvSpec | None:
        return self.__dict__.get("_gym_spec")

    @spec.setter
    def spec(self, value) -> None:
        if value is not None and ":" not in value.id:
            value = dataclasses.replace(value, id=f"{__name__.split('.')[0]}:{value.id}")
        self.__dict__["_gym_spec"] = value

    # ------------------------------------------------------------------ configuration
    @property
    def _default_sim_config(self):
        return SimConfig(
            sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ,
            # contact_offset dominates the particle cost (0.02 -> 0.002 is ~10x faster) at no loss here
            scene_config=SceneConfig(contact_offset=0.002, solver_position_iterations=4,
                                     solver_velocity_iterations=1, bounce_threshold=0.5),
            gpu_memory_config=GPUMemoryConfig(found_lost_pairs_capacity=2**25, max_rigid_patch_count=2**19,
                                              max_rigid_contact_count=2**21),
        )

    @property
    def _default_sensor_configs(self):
        eye = np.array(TOP_CAMERA_EYE)
        pose = sapien_utils.look_at(eye, eye - [0, 0, 1.0], up=(1, 0, 0))
        s = self.top_camera_size
        return [CameraConfig("top", pose, s, s, fov=0.56, near=0.05, far=3.0)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at([0.95, -0.5, 0.7], [0.45, 0.0, 0.15])
        return CameraConfig("render_camera", pose, 512, 512, 0.9, 0.01, 10)

    def _setup_scene(self):
        super()._setup_scene()
        if self.scene.can_render():  # the renderer outlives this scene (render_meshes.keep_renderer)
            keep_renderer(self._render_device)

    def _load_agent(self, options: dict):
        super()._load_agent(options, [LEFT_BASE, RIGHT_BASE])
        if self.spatula_stiffness is not None and self.control_mode_name == "pd_ee_pose_compliant":
            arm = self.right_agent.controller.controllers["arm"]
            arm.config.stiffness = self.spatula_stiffness
            arm.set_drive_property()

    def _load_scene(self, options: dict):
        table = self.scene.create_actor_builder()
        table.add_box_collision(TABLE_POSE, half_size=list(TABLE_HALF_SIZE))
        table.add_box_visual(TABLE_POSE, half_size=list(TABLE_HALF_SIZE),
                             material=sapien.render.RenderMaterial(base_color=[0.72, 0.72, 0.70, 1]))
        table.initial_pose = sapien.Pose()
        self.table = table.build_static(name="table")
        self.ground = build_ground(self.scene, altitude=-0.76)
        rng = np.random.default_rng(int(self._batched_episode_rng[0].randint(2**31)))
        kind = self.content_choice if self.content_choice != "random" else str(rng.choice(sorted(CONTENT_TYPES)))
        self.content_params = ContentParams.sample(kind, rng)
        self.particles = Particles(self.scene, self.content_params, self.num_particles, rng)
        self._load_task_scene(options)

    def _load_task_scene(self, options: dict):
        """The task's own objects (a plate, ...), built after the table and the content."""

    def _after_reconfigure(self, options: dict):
        super()._after_reconfigure(options)
        for cached in ("_arm_bodies", "_under_table", "_top_matrices"):  # of the scene this reconfiguration replaced
            self.__dict__.pop(cached, None)
        if not self.gpu_sim_enabled:  # the tools' boxes for the spatula-wok contact broad phase
            self._tool_bodies = (self.left_agent.tool._bodies[0], self.right_agent.tool._bodies[0])
            self._tool_boxes = tuple(BoxSet(body) for body in self._tool_bodies)

    def _load_lighting(self, options: dict):
        """ManiSkill's default lights; with `lighting_randomization` r, each light's intensity is scaled by
        U(1 - r, 1 + r) and tinted per channel by U(1 - r/2, 1 + r/2), drawn at each (re)configuration."""
        r = self.lighting_randomization
        rng = np.random.default_rng(int(self._batched_episode_rng[0].randint(2**31))) if r else None

        def colour(base: float) -> list[float]:
            if rng is None:
                return [base] * 3
            return (base * rng.uniform(1 - r, 1 + r) * rng.uniform(1 - r / 2, 1 + r / 2, 3)).tolist()

        self.scene.set_ambient_light(colour(0.3))
        self.scene.add_directional_light([1, 1, -1], colour(1.0), shadow=self.enable_shadow, shadow_scale=5,
                                         shadow_map_size=2048)
        self.scene.add_directional_light([0, 0, -1], colour(1.0))

    def _setup_sensors(self, options: dict):
        super()._setup_sensors(options)
        if self._render_device.is_cpu():  # on lavapipe SAPIEN's BRDF table costs seconds (render_meshes.skip_brdf_table)
            for sub_scene in self.scene.sub_scenes:
                skip_brdf_table(sub_scene.render_system)

    def _set_flat_action_space(self):
        dim = 12 if self.control_mode_name in POSE_MODES else 14
        if self.control_mode_name in POSE_MODES:
            low = np.array([-0.2, -0.9, -0.1, -np.pi, -np.pi, -np.pi] * 2, dtype=np.float32)
            high = np.array([1.0, 0.9, 1.0, np.pi, np.pi, np.pi] * 2, dtype=np.float32)
        else:
            joint_limits = self.left_agent.robot.get_qlimits()[0].cpu().numpy()
            low = np.tile(joint_limits[:, 0], 2).astype(np.float32)
            high = np.tile(joint_limits[:, 1], 2).astype(np.float32)
        self.single_action_space = gym.spaces.Box(low, high, (dim,), np.float32)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs) \
            if self.num_envs > 1 else self.single_action_space
        # what _bounded clips each step against, built once: the bounds, and which entries are Euler angles
        self._action_low = torch.as_tensor(low, device=self.device)
        self._action_high = torch.as_tensor(high, device=self.device)
        self._action_angles = torch.zeros(dim, dtype=torch.bool, device=self.device)
        if self.control_mode_name in POSE_MODES:
            self._action_angles[[3, 4, 5, 9, 10, 11]] = True

    @property
    def control_mode_name(self) -> str:
        return self.left_agent.control_mode

    @property
    def left_agent(self) -> PandaWok:
        return self.agent.agents[0]

    @property
    def right_agent(self) -> PandaSpatula:
        return self.agent.agents[1]

    # ------------------------------------------------------------------ episode
    def reset(self, seed=None, options=None):
        self.finish_top_image()  # a reconfiguration would free the camera under the picture in flight
        # ManiSkill seeds its own RNGs; gymnasium's `np_random` (checked by its env checker) is seeded too.
        if seed is not None:
            gym.Env.reset(self, seed=int(np.atleast_1d(seed)[0]))
        obs, info = super().reset(seed=seed, options=options)
        if self.gpu_sim_enabled and self.settle_steps and "env_idx" not in (options or {}):
            # the GPU settles after ManiSkill has applied the reset to the GPU buffers; it steps every env, so
            # only a full reset settles (a partial one would move the envs still running)
            self._settle()
            self._tracked_step[:] = -1  # the first observation tracks the settled content
            obs, info = self.get_obs(), dict(self.get_info(), reconfigure=info.get("reconfigure"))
        return obs, info

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            b = len(env_idx)
            for agent, qpos in zip((self.left_agent, self.right_agent), self.REST_QPOS):
                noise = torch.randn((b, 7)) * self.robot_init_qpos_noise
                agent.reset(torch.as_tensor(qpos, dtype=torch.float32) + noise)  # one by one: MultiAgent.reset bug
                agent.robot.set_pose(agent.robot.initial_pose)
            self._init_episode_state(env_idx, options)
            self._init_task_state(env_idx, options)
            spec = CONTENT_TYPES[self.content_params.kind]
            lo, hi = torch.tensor([spec.cohesion[0], spec.viscosity[0]]), torch.tensor([spec.cohesion[1], spec.viscosity[1]])
            u = torch.rand((b, 2))
            self.cohesion[env_idx] = lo[0] + u[:, 0] * (hi[0] - lo[0])
            self.viscosity[env_idx] = lo[1] + u[:, 1] * (hi[1] - lo[1])
            self._place_particles(env_idx)
        if not self.gpu_sim_enabled and self.settle_steps:
            self._settle()

    def _init_episode_state(self, env_idx, options):
        n = self.num_envs
        if not hasattr(self, "cohesion") or self.cohesion.shape[0] != n:
            z = lambda dtype=torch.float32: torch.zeros(n, dtype=dtype, device=self.device)  # noqa: E731
            self.cohesion, self.viscosity = z(), z()
            self._quality = {key: z() for key in QUALITY_KEYS}  # as the task last refreshed them
            self.spilled = torch.zeros(n, self.num_particles, dtype=torch.bool, device=self.device)
            self.spill_exit = torch.zeros(n, self.num_particles, 3, device=self.device)  # wok frame, when it spilled
            self._tracked_step = torch.full((n,), -1, dtype=torch.int32, device=self.device)
            self._ik_failed, self._action_clipped = z(torch.bool), z(torch.bool)  # of the last step
            per_particle = lambda dtype: torch.zeros(n, self.num_particles, dtype=dtype, device=self.device)  # noqa: E731
            # heat exposure: control steps each particle has spent on the wok's inner surface, its current and
            # longest unbroken stay there, and the last step it touched it
            self.heat_steps, self.heat_run, self.heat_longest = (per_particle(torch.int32) for _ in range(3))
            self.last_touch = per_particle(torch.int32)
            self.pile_half = per_particle(torch.bool)
        self._ik_failed[env_idx] = False
        self._action_clipped[env_idx] = False
        self.spilled[env_idx] = False
        self._tracked_step[env_idx] = -1
        for buffer in (self.heat_steps, self.heat_run, self.heat_longest):
            buffer[env_idx] = 0
        self.last_touch[env_idx] = -1
        self._quality = {key: value.clone() for key, value in self._quality.items()}  # earlier infos keep theirs
        for value in self._quality.values():
            value[env_idx] = 0


    def _init_task_state(self, env_idx, options):
        """The task's per-episode buffers and options, at every (partial) reset."""

    def _place_particles(self, env_idx):
        """A jittered pack in the bottom of the bowl, in the wok's rest frame."""
        r = self.content_params.radius
        grid = bowl_pack(r)[: self.num_particles]
        if len(grid) < self.num_particles:
            raise ValueError(f"{self.num_particles} particles of radius {r * 1000:.1f} mm do not fit in the wok")
        pts = torch.as_tensor(grid, dtype=torch.float32, device=self.device) + torch.as_tensor(WOK_REST_POSITION, dtype=torch.float32, device=self.device)
        jitter = (torch.rand((self.num_envs, self.num_particles, 3), device=self.device) - 0.5) * 0.1 * r
        all_pos = self.particles.positions().to(self.device)
        all_pos[env_idx] = pts[None] + jitter[env_idx]
        self.particles.set_positions(all_pos)
        # the mixing index's two labels: the half of the pile (the wok's y, which is world y at rest) each
        # particle starts in
        y = all_pos[env_idx][..., 1]
        self.pile_half[env_idx] = y < y.median(dim=-1, keepdim=True).values

    def _settle(self):
        """Let the content come to rest in the still wok before the episode's first observation: `settle_steps`
        physics steps with the arms held where they are (the CPU in `_initialize_episode`, the GPU in `reset`)."""
        for agent in self.agent.agents:
            agent.robot.set_joint_drive_targets(agent.robot.get_qpos(), joints=agent.robot.get_active_joints())
        if self.gpu_sim_enabled:
            self.scene.px.gpu_apply_articulation_target_position()
        for _ in range(self.settle_steps):
            self._before_simulation_step()
            self.scene.step()
        if self.gpu_sim_enabled:
            self.scene._gpu_fetch_all()

    # ------------------------------------------------------------------ stepping
    def _step_action(self, action):
        if isinstance(action, (np.ndarray, torch.Tensor)):
            action = torch.as_tensor(action, dtype=torch.float32, device=self.device)
            dim = self.single_action_space.shape[0]
            if action.shape[-1] != dim:
                raise ValueError(f"{self.TASK_ID} ({self.control_mode_name}) takes {dim}-D actions "
                                 f"{self.ACTION_LAYOUT}, got shape {tuple(action.shape)}")
            if not torch.isfinite(action).all():
                raise ValueError("action contains NaN or inf")
            action = self._bounded(self._both_arms(action.reshape(-1, dim)))
            half = action.shape[-1] // 2
            wok, spatula = action[:, :half], action[:, half:]  # [wok arm | spatula arm], poses or joints
            if self.control_mode_name in POSE_MODES:
                wok, spatula = self._root_frame(wok, self.left_agent), self._root_frame(spatula, self.right_agent)
            uids = list(self.agent.agents_dict)  # [wok arm, spatula arm], the order of robot_uids
            action = {uids[0]: wok, uids[1]: spatula}
        else:  # ManiSkill's own dict of per-agent actions, passed through as given
            self._action_clipped = torch.zeros_like(self._action_clipped)
        out = super()._step_action(action)
        self._ik_failed = self._ik_failures()
        return out

    def _both_arms(self, action: torch.Tensor) -> torch.Tensor:
        """(B, 12 or 14) the two arms' action from the task's action (B, dim); a one-arm task fills in the other."""
        return action

    def _root_frame(self, pose: torch.Tensor, agent) -> torch.Tensor:
        """(B, 6) world-frame tool poses -> the arm's root-frame pd_ee_pose action (numpy for one CPU env)."""
        if self.gpu_sim_enabled:
            return world_to_root_action(pose, agent.robot.pose)
        root = agent.robot._objs[0].root_pose
        return torch.as_tensor(world_to_root_action_np(pose[0].numpy(), root)[None], dtype=torch.float32)

    def _bounded(self, action: torch.Tensor) -> torch.Tensor:
        """The action within the action space, as ManiSkill clips its normalised actions: positions (and joint
        targets) are clipped to the space's bounds; Euler angles outside [-pi, pi] are wrapped into it (the same
        pose). `action_clipped` in info says which envs had a position or joint target clipped. Values inside
        the bounds stay bit-identical."""
        angles = self._action_angles
        clipped = torch.minimum(torch.maximum(action, self._action_low), self._action_high)
        wrapped = torch.where(action.abs() > np.pi, torch.remainder(action + np.pi, 2 * np.pi) - np.pi, action)
        self._action_clipped = ((clipped != action) & ~angles).any(-1)
        return torch.where(angles, wrapped, clipped)

    def _ik_failures(self) -> torch.Tensor:
        """(num_envs,) True where an arm's IK found no joint targets for the commanded tool pose this step, so
        the arm holds its posture. ManiSkill's CPU controller then targets its start posture itself (the same
        tensor object), which is what this reads; its GPU IK takes one step and never fails."""
        failed = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        if self.control_mode_name not in POSE_MODES or self.gpu_sim_enabled:
            return failed
        for agent in self.agent.agents:
            arm = agent.controller.controllers["arm"]
            failed |= arm._target_qpos is arm._start_qpos
        return failed

    def _before_simulation_step(self):
        self.particles.apply_cohesion(self.cohesion, self.viscosity, 1.0 / SIM_FREQ)

    # ------------------------------------------------------------------ task state
    def content_state(self) -> dict[str, torch.Tensor]:
        """Privileged content state from particles, in the wok frame (wok frame: rim centre, z up)."""
        if self.gpu_sim_enabled:
            wok = self.left_agent.tool.pose
            rot, origin, pos = wok.to_transformation_matrix()[:, :3, :3], wok.p, self.particles.positions()
            return self._content_measures(torch, (pos - origin[:, None, :]) @ rot, self.spilled, origin)
        # one CPU env: the same arithmetic on numpy arrays (far less per-op overhead than torch at this size)
        m = self._tool_bodies[0].entity_pose.to_transformation_matrix()
        local = ((self.particles.positions_np() - m[:3, 3]) @ m[:3, :3])[None]  # R^T (p - c), row-wise
        state = self._content_measures(np, local, self.spilled.numpy(), m[None, :3, 3])
        return {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float32 if v.dtype.kind == "f" else None))
                for k, v in state.items()}

    def _content_measures(self, xp, local, spilled, origin) -> dict:
        """content_state's measures from the particles' wok-frame positions `local` (num_envs, N, 3), in the
        array library `xp` (numpy or torch) that the inputs come in."""
        r = self.content_params.radius
        radial = xp.sqrt(local[..., 0] ** 2 + local[..., 1] ** 2)
        outside_rim = radial > WOK.rim_radius + WOK.lip_width + r
        below_bowl = local[..., 2] < -(WOK.depth + WOK.wall + 2 * r)
        spilled_now = (outside_rim & (local[..., 2] < 0.0)) | below_bowl
        in_wok = ~(spilled | spilled_now)
        count = xp.clip(in_wok.sum(-1), 1, None)
        centroid = (local * in_wok[..., None]).sum(1) / count[:, None]
        delta = xp.clip(xp.sqrt(centroid[:, 0] ** 2 + centroid[:, 1] ** 2) / WOK.rim_radius, 0, 1)
        # how close the outermost particle comes to the rim (1 = at the rim, beyond 1.1 it has left the lip)
        reach = xp.amax(xp.where(in_wok, radial, 0.0), -1) / WOK.rim_radius
        # ... and how far it reaches along the push axis past the wok's axis, toward the front rim (+x) and the
        # back rim (-x); 0 where none of it lies on that side
        reach_front = xp.clip(xp.amax(xp.where(in_wok, local[..., 0], 0.0), -1), 0.0, None) / WOK.rim_radius
        reach_back = xp.clip(xp.amax(xp.where(in_wok, -local[..., 0], 0.0), -1), 0.0, None) / WOK.rim_radius
        # on the hot surface: within HEAT_CONTACT_GAP of the bowl's inner sphere, below the rim (the sphere's
        # centre is above the rim, so a point below the rim and that far from it is on the bowl's side)
        above = local[..., 2] - WOK.sphere_centre_z
        from_centre = xp.sqrt(radial ** 2 + above ** 2)
        on_wok = in_wok & (from_centre >= WOK.sphere_radius - r - self.HEAT_CONTACT_GAP) & (local[..., 2] < 0.0)
        return dict(centroid=centroid, displacement=delta, reach=reach, reach_front=reach_front, reach_back=reach_back,
                    out_of_wok=spilled_now, local=local,
                    wok_position=origin, in_wok=in_wok, on_wok=on_wok)

    def _track(self, state):
        """Advance the per-env bookkeeping once per control step (evaluate() may be called more often): spill,
        heat exposure, then the task's own (`_track_task`)."""
        step = self.elapsed_steps.to(torch.int32).to(self.device) if torch.is_tensor(self.elapsed_steps) \
            else torch.full((self.num_envs,), int(self.elapsed_steps), dtype=torch.int32, device=self.device)
        fresh = step != self._tracked_step
        if not fresh.any():
            return
        self._tracked_step = torch.where(fresh, step, self._tracked_step)
        newly = self._spilled_now(state) & fresh[:, None] & ~self.spilled
        if newly.any():  # where, in the wok's frame, each particle left it
            self.spill_exit = torch.where(newly[..., None], torch.as_tensor(state["local"], device=self.device),
                                          self.spill_exit)
        self.spilled |= newly
        touching = state["on_wok"]
        run = (self.heat_run + 1) * touching
        if not fresh.all():  # evaluate() at a partial reset (GPU): only the reset envs advance
            touching = touching & fresh[:, None]
            run = torch.where(fresh[:, None], run, self.heat_run)
        self.heat_steps += touching
        self.heat_run = run
        self.heat_longest = torch.maximum(self.heat_longest, self.heat_run)
        self.last_touch = torch.where(touching, step[:, None], self.last_touch)
        self._track_task(state, fresh, step)

    def _spilled_now(self, state) -> torch.Tensor:
        """(num_envs, N) the particles that count as spilled at this step; once spilled, always spilled. Default:
        out of the wok (past the rim and below it, or below the bowl)."""
        return state["out_of_wok"]

    def _track_task(self, state, fresh: torch.Tensor, step: torch.Tensor):
        """The task's per-control-step bookkeeping; `fresh` marks the envs that advanced, `step` their step."""

    def _refresh_quality(self, where: torch.Tensor, state) -> None:
        """Replace the cooking-quality values that `info` carries by their values now, in the envs `where`."""
        fresh_quality = self.cooking_quality(state["in_wok"], state["local"])
        for key, value in fresh_quality.items():
            self._quality[key] = torch.where(where, value, self._quality[key])

    def scene_info(self, state) -> dict:
        """What every task's `info` holds: the content's displacement, reach and centroid, spill, the spatula-wok
        force, the tool poses, IK and clipping flags and the cooking-quality measures."""
        spill_count = self.spilled.sum(-1)
        return dict(
            displacement=state["displacement"],
            content_reach=state["reach"],
            content_reach_front=state["reach_front"],
            content_reach_back=state["reach_back"],
            centroid=state["centroid"],
            spill_count=spill_count,
            spill_fraction=spill_count.float() / self.num_particles,
            spatula_wok_force=self.spatula_wok_force().norm(dim=-1),
            tool_poses=self.tool_poses(),
            ik_failed=self._ik_failed.clone(),
            action_clipped=self._action_clipped.clone(),
            **self._quality,  # replaced, never written in place (but for a fresh copy at reset)
        )

    def step(self, action):
        """ManiSkill's step, with the suite's success rule: `terminated` is the task's `fail` only. A success is
        a state to hold until the time limit ends the episode, not an end."""
        obs, reward, _, truncated, info = super().step(action)
        terminated = info["fail"].clone() if "fail" in info else torch.zeros_like(info["success"])
        return obs, reward, terminated, truncated, info

    HEAT_CONTACT_GAP = 0.001  # m: a particle this close to the bowl's inner surface counts as on the hot wok
    MIXING_CELLS = 4  # per side of the wok-frame xy grid the mixing index samples

    def spill_exits(self) -> list[torch.Tensor]:
        """Per env, (n_spilled, 3) wok-frame positions of the spilled particles at the step each was found
        spilled: which side of the wok the content left by."""
        return [self.spill_exit[i][self.spilled[i]] for i in range(self.num_envs)]

    def cooking_quality(self, in_wok: torch.Tensor | None = None, local: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """How well the content is being stir-fried, beside displacement, now (each (num_envs,), over the
        particles still in the wok). `info` carries them as the task last refreshed them (StirFry: at each cycle
        start; computing them every step would be a large share of the step, docs/design.md):

        - `heat_exposure_cv`: coefficient of variation of the particles' time on the wok's inner surface (0:
          every piece equally heated);
        - `heat_touched_recent`: share of particles that touched it since the task's `_recent_since()` step
          (StirFry: the last 4 cycles);
        - `heat_longest_contact_s`: the longest unbroken stay of any particle on it (burn risk);
        - `mixing_index`: Lacey's index of the two halves the pile started in, sampled on a
          `MIXING_CELLS` x `MIXING_CELLS` grid of the wok's plane (0: as segregated as at the start, 1: random).
        """
        if in_wok is None or local is None:
            state = self.content_state()
            in_wok, local = state["in_wok"], state["local"]
        count = in_wok.sum(-1).clamp_min(1)
        heat = self.heat_steps.float() * in_wok
        mean = heat.sum(-1) / count
        std = (((heat - mean[:, None]) ** 2) * in_wok).sum(-1).div(count).sqrt()
        since = self._recent_since()
        recent = ((self.last_touch >= since[:, None]) & in_wok).sum(-1) / count  # never touched: last_touch -1
        longest = (self.heat_longest * in_wok).amax(-1).float() / self.control_freq
        return dict(heat_exposure_cv=torch.where(mean > 0, std / mean.clamp_min(1e-9), torch.zeros_like(mean)),
                    heat_touched_recent=recent.float(), heat_longest_contact_s=longest,
                    mixing_index=self._lacey(in_wok, local))

    def _recent_since(self) -> torch.Tensor:
        """(num_envs,) the control step since which a touch of the hot wok counts as recent (default: the
        episode start)."""
        return torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)

    def _lacey(self, in_wok: torch.Tensor, local: torch.Tensor) -> torch.Tensor:
        """Lacey's mixing index M = (s0^2 - s^2) / (s0^2 - sr^2) of the start-half labels over grid cells."""
        cells = self.MIXING_CELLS
        ij = ((local[..., :2] + WOK.rim_radius) / (2 * WOK.rim_radius) * cells).long().clamp(0, cells - 1)
        cell = (ij[..., 0] * cells + ij[..., 1]) * in_wok + (~in_wok) * cells * cells  # spilled: a discard cell
        ones = in_wok.float()
        n_cell = torch.zeros(cell.shape[0], cells * cells + 1, device=local.device).scatter_add_(1, cell, ones)
        a_cell = torch.zeros_like(n_cell).scatter_add_(1, cell, ones * self.pile_half)
        n_cell, a_cell = n_cell[:, :-1], a_cell[:, :-1]
        used = n_cell >= 3  # a cell needs a few particles for its concentration to mean anything
        n_used = (n_cell * used).sum(-1).clamp_min(1)
        p = (a_cell * used).sum(-1) / n_used
        conc = a_cell / n_cell.clamp_min(1)
        s2 = ((conc - p[:, None]) ** 2 * n_cell * used).sum(-1) / n_used
        s0 = p * (1 - p)
        sr = s0 / (n_used / used.sum(-1).clamp_min(1))
        return ((s0 - s2) / (s0 - sr).clamp_min(1e-9)).clamp(0, 1)

    def spatula_wok_force(self) -> torch.Tensor:
        """(num_envs, 3) contact force of the wok on the spatula over the last physics step [N]."""
        if self.gpu_sim_enabled:
            return self.scene.get_pairwise_contact_forces(self.right_agent.tool, self.left_agent.tool)
        # CPU: ManiSkill's helper walks every contact through several layers of Python. A broad phase over the
        # tools' boxes (stirfry_tasks.contact) settles most steps, where the tools are apart and the force is
        # exactly zero; otherwise one direct pass over PhysX's contact list with identity tests (pybind11
        # hands back the registered wrapper of each component) does the filter.
        wok, spatula = self._tool_bodies
        if not boxes_may_touch(self._tool_boxes[0], wok.entity_pose, self._tool_boxes[1], spatula.entity_pose):
            return torch.zeros(1, 3, dtype=torch.float32, device=self.device)
        impulse = np.zeros(3)
        for contact in self.scene.px.get_contacts():
            b0, b1 = contact.bodies
            if (b0 is spatula and b1 is wok) or (b0 is wok and b1 is spatula):
                total = sum(point.impulse for point in contact.points)
                impulse += total if b0 is spatula else -total
        return torch.as_tensor(impulse * self.sim_freq, dtype=torch.float32, device=self.device)[None]

    ENV_STATE_NAMES = ENV_STATE_NAMES

    @staticmethod
    def environment_state(info: dict) -> torch.Tensor:
        """(num_envs, 5) the privileged content state as datasets and LeRobot store it (ENV_STATE_NAMES)."""
        return torch.cat([info["displacement"][:, None], info["centroid"], info["spill_fraction"][:, None]], -1)

    def top_image(self) -> torch.Tensor:
        """(num_envs, H, W, 3) uint8 top-camera image now, in any obs mode (render on demand, e.g. at 10 Hz).

        The same image as ManiSkill's sensor path (`_get_obs_sensor_data`), bit for bit, at less cost on the CPU
        renderer, which rasterises every triangle it is given: the arm links wholly outside the camera's view
        (`arm_links_out_of_view`; the scene casts no shadows, so they add nothing to the image) are hidden while
        it renders, and only the colour texture is read back, not the depth beside it. So is the ground, which the
        table hides from the camera (`bodies_under_the_table`)."""
        return self.start_top_image().read()

    def start_top_image(self) -> "TopPicture":
        """Starts rendering `top_image` of the scene as it is now and returns its picture, read back on its first
        `read()`. lavapipe renders in a queue thread of its own, so what the caller does until then (the next step's
        physics, say) runs beside the rendering, on another core. The picture is of this instant: stepping does not
        move the render scene, only `update_render` does, and that waits for the picture in flight
        (`finish_top_image`), as do a reset, `render()`, the sensor path and `close()`."""
        self.finish_top_image()  # one picture in flight at a time
        camera = self.scene.sensors["top"]
        hidden = [] if self.gpu_sim_enabled else self.arm_links_out_of_view() + self.bodies_under_the_table()
        for body in hidden:
            body.visibility = 0.0
        try:
            self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
            camera.capture()  # the draws are recorded with the visibility of now: restoring it after is safe
        finally:
            for body in hidden:
                body.visibility = 1.0
        self._top_in_flight = TopPicture(self)
        return self._top_in_flight

    def finish_top_image(self) -> None:
        """Waits for the picture in flight, if any, and keeps its image in it."""
        picture, self._top_in_flight = self._top_in_flight, None
        if picture is not None:
            picture.image = self.scene.sensors["top"].get_obs(rgb=True, depth=False, position=False,
                                                              segmentation=False)["rgb"]

    def render(self):
        self.finish_top_image()  # the human view's update_render and capture would race the picture in flight
        return super().render()

    def _get_obs_sensor_data(self, apply_texture_transforms: bool = True) -> dict:
        self.finish_top_image()
        return super()._get_obs_sensor_data(apply_texture_transforms)

    def close(self):
        self.finish_top_image()
        return super().close()

    @property
    def arm_render_bodies(self) -> list:
        """The render bodies of both arms' links, tools included (CPU sim: one scene)."""
        if not hasattr(self, "_arm_bodies"):
            self._arm_bodies = [body for agent in self.agent.agents for link in agent.robot.links for obj in link._objs
                                if (body := obj.entity.find_component_by_type(sapien.render.RenderBodyComponent))]
        return self._arm_bodies

    def top_camera_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """The top camera's (3, 4) world -> OpenCV camera extrinsic and (3, 3) intrinsic matrices, float64 (the
        camera is fixed in its scene: read once a reconfiguration)."""
        if not hasattr(self, "_top_matrices"):
            camera = self.scene.sensors["top"].camera
            self._top_matrices = tuple(m[0].cpu().numpy().astype(np.float64)
                                       for m in (camera.get_extrinsic_matrix(), camera.get_intrinsic_matrix()))
        return self._top_matrices

    def arm_links_out_of_view(self) -> list:
        """The render bodies of the arms' links (CPU sim) whose bounding box lies wholly outside the top camera's
        view, one pixel of margin: every corner beyond the same side of the view frustum, or nearer than its
        near plane. The test is conservative: a link that might show is never among them. All links are tested
        in one array operation (a loop over them took 0.6 ms of a 10 ms frame)."""
        bodies = self.arm_render_bodies
        extrinsic, k = self.top_camera_matrices()
        boxes = np.stack([body.get_global_aabb_fast() for body in bodies])          # (links, 2, 3) [min; max]
        corners = boxes[:, BOX_CORNERS, [0, 1, 2]]                                   # (links, 8, 3) world
        x, y, z = np.moveaxis(corners @ extrinsic[:, :3].T + extrinsic[:, 3], -1, 0)  # camera frame, (links, 8) each
        u, v, size = k[0, 0] * x + k[0, 2] * z, k[1, 1] * y + k[1, 2] * z, self.top_camera_size  # pixel * z
        # pixel * z beyond [-1, size + 1] on one side for every corner: one pixel of margin
        outside = ((u < -z).all(1) | (u > (size + 1) * z).all(1) | (v < -z).all(1) | (v > (size + 1) * z).all(1)
                   | (z < self.scene.sensors["top"].config.near).all(1))
        return [body for body, out in zip(bodies, outside) if out]

    def bodies_under_the_table(self) -> list:
        """The ground's render bodies (CPU sim) when the table top covers the top camera's whole view: the rays
        through the image's four corners meet the top's plane inside it, so every ray meets the table before
        anything below it. Otherwise none."""
        if not hasattr(self, "_under_table"):
            extrinsic, k = self.top_camera_matrices()
            rotation, eye = extrinsic[:, :3], -extrinsic[:, :3].T @ extrinsic[:, 3]
            size = self.top_camera_size
            corners = np.array([[u, v, 1.0] for u in (0, size) for v in (0, size)])
            rays = (rotation.T @ np.linalg.solve(k, corners.T)).T                  # world directions
            top = TABLE_POSE.p[2] + TABLE_HALF_SIZE[2]                               # the table top's height
            reach = (top - eye[2]) / rays[:, 2]
            hits = eye[:2] + reach[:, None] * rays[:, :2]
            covered = bool(np.all(reach > 0) and np.all(np.abs(hits[:, 0] - TABLE_CENTRE_X) < TABLE_HALF_SIZE[0])
                           and np.all(np.abs(hits[:, 1]) < TABLE_HALF_SIZE[1]))
            self._under_table = [body for obj in self.ground._objs
                                 if (body := obj.find_component_by_type(sapien.render.RenderBodyComponent))] if covered else []
        return self._under_table

    def tool_poses(self) -> torch.Tensor:
        """(num_envs, 12) world [left | right] (x, y, z, roll, pitch, yaw) of the wok and spatula frames."""
        if self.gpu_sim_enabled:
            return torch.cat([pose_to_xyzrpy(self.left_agent.tool.pose), pose_to_xyzrpy(self.right_agent.tool.pose)], -1)
        poses = [pose_to_xyzrpy_np(agent.tool._bodies[0].entity_pose) for agent in self.agent.agents]
        return torch.as_tensor(np.concatenate(poses)[None], dtype=torch.float32)


class TopPicture:
    """The top camera's picture of a `WokSceneEnv` at one instant (`start_top_image`): `read()` gives its (num_envs,
    H, W, 3) uint8 image, waiting for the rendering on the first read."""

    def __init__(self, env: WokSceneEnv):
        self._env, self.image = env, None

    def read(self) -> torch.Tensor:
        if self.image is None:
            self._env.finish_top_image()
        return self.image
