"""Configuration of the decoupled stir-fry policy; defaults are the paper's hyper-parameters (sec. V-B)."""

from __future__ import annotations

from dataclasses import dataclass, field

from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import FeatureType, NormalizationMode
from lerobot.optim.optimizers import AdamConfig
from lerobot.optim.schedulers import CosineDecayWithWarmupSchedulerConfig

from stirfry_tasks.spec import CAMERA_HZ, DEFAULT_TASK

from .features import ACTION, POSE_DIM, POSES, STATE, clock_width


TOKEN_LAYOUTS = ("mixed", "per_feature")
FOLLOWER_FRAMES = ("wok", "world", "bowl")
PHASE_INPUT_TASKS = ("WokServe-v1",)  # tasks whose follower reads the leader's clock unless told (`phase_input`)


@PreTrainedConfig.register_subclass("structured_transformer")
@dataclass
class StructuredTransformerConfig(PreTrainedConfig):
    """Leader (wok, left arm): three DMPs per cycle fitted from the training episodes' commanded wok poses and
    phase labels when the policy is built by lerobot-train (stored in buffers, restored by from_pretrained).
    Follower (spatula, right arm): the Structured-Transformer, trained on windows of `context` commanded
    poses with teacher forcing and a soft-DTW loss, the spatula in the wok's frame (`follower_frame`); at run
    time it is auto-regressive and incremental.

    Closed loop (`feedback`): the top camera (`observation.images.top`) is measured at `feedback_hz`; after each
    cycle its maximum displacement is compared with the target learned from the demonstrations' video and the
    leader's push is adjusted; the remaining cycles are replanned and the follower generates the spatula for them.

    WokServe-v1 (`task`): the leader is a static phase and one DMP per serve phase (stirfry_policy.dmp.ServeLeader);
    the closed loop looks into the wok once it is back at rest after a serve, reads the food left in it from the
    top camera, and serves again while more than `residue_goal` is left (at most `max_serves` serves).

    Inputs: `observation.state` (12-D achieved tool poses, world frame), `observation.images.top` (feedback).
    Output: `action` (12-D commanded).
    """

    # the suite's task (stirfry_tasks.TASKS) the policy is for: None takes the training dataset's (lerobot-train);
    # a checkpoint saved before the suite had a second task is StirFry-v1's
    task: str | None = None

    # Structured-Transformer (paper: h_en = h_em = h_de = 210, N = 3, 3 heads, dropout 0.1)
    hidden_dim: int = 210
    n_encoder_layers: int = 3
    n_decoder_layers: int = 3
    n_heads: int = 3
    feedforward_dim: int = 420      # 2h; the paper gives no width (the choice: docs/design.md)
    dropout: float = 0.1
    use_graph: bool = True          # False: a vanilla Transformer (encoder-decoder attention on the encoder)
    # "mixed": the paper's layout, every block mixes the six 35-wide feature slots; "per_feature": the slots stay
    # per feature up to the graph (block-diagonal maps, one attention head per feature, sparse graph edges;
    # network.py). The comparison: docs/results.md, "Coordination"
    token_layout: str = "mixed"
    # the frame the follower reads and predicts the spatula in. "wok": its pose relative to the wok's (position
    # in the wok's axes, turn relative to the wok's), as the demonstrator holds it; then a follower that trails
    # the wok by a step or two still holds the blade where it was on the bowl. "world": the spatula's world pose,
    # as the paper; a lag then slides the bowl under the blade at the wok's speed (docs/design.md, "Follower").
    # "bowl": the wok's frame with the height replaced by the blade's height above where it meets the bowl
    # (agents.to_bowl_frame), so that contact is one number (the press) wherever the blade is over the bowl
    follower_frame: str = "wok"
    context: int = 64               # window length in control steps (training chunk and inference context)
    # steps the follower's window keeps when it is full and slides (inference.IncrementalFollower re-primes on
    # them): the fewer it keeps, the more context a re-primed step loses and the larger the command's step there
    # (benchmarks/force_peaks.py: keeping half, a slide drops the commanded blade 1.5-2 mm in a step and the
    # compliant arm strikes the bowl at up to 19 N). None: three quarters of the window
    window_keep: int | None = None
    # the follower reads, beside the wok's pose, the leader's clock: its phase and the progress through it
    # (features.leader_clock), from the leader's plan at run time and the demonstrations' phase labels in
    # training. In WokServe-v1 the spatula strokes while the wok holds still (the scrape), so nothing in the
    # wok's motion says when to stroke; in StirFry-v1 every spatula motion answers a wok motion, and the
    # follower reads the wok alone, as the paper's. None: the task's (on for PHASE_INPUT_TASKS), fixed in the
    # saved config when the policy is built
    phase_input: bool | None = None
    # loss
    soft_dtw_gamma: float = 0.1
    mse_weight: float = 0.0         # 0: pure DTW loss as in the paper
    # Gaussian noise (normalised units) on the teacher-forced decoder inputs. At 50 Hz consecutive spatula
    # poses are nearly equal, so a clean teacher-forced decoder learns to copy its last input and drifts when
    # auto-regressive; inputs corrupted by about their own spread (1 std) make it read the wok stream instead.
    # 0 = the paper's plain forcing; 0.3 the former default (docs/results.md, "Coordination")
    teacher_noise: float = 1.0
    # leader
    dmp_basis: int = 40
    plan_cycles: int = 12           # cycles the leader plans after a reset
    train_split_only: bool = True   # fit the leader on the dataset's train split (meta/stirfry_episodes.json)
    # closed loop (paper sec. VI-B; rule in stirfry_policy/feedback.py): the top camera's per-cycle
    # maximum displacement is driven to the demonstrations' by adjusting the leader's push; False = open loop
    feedback: bool = True
    feedback_hz: int = CAMERA_HZ    # camera frames measured per second (the paper's 10 Hz)
    push_sensitivity: float = 2.7   # prior d(delta)/d(push) [1/m] (benchmarks/push_sensitivity.py)
    feedback_deadband: float = 0.02
    max_push_step: float = 0.04     # [m] per feedback round
    # [m] the closed loop's first push, below the demonstrated one: the target is approached from below,
    # because an overshooting stroke can spill and an undershooting one cannot; three cycles run with it
    # before the first round can act
    initial_push: float = -0.03
    # steps that raise the displacement are scaled by this (< 1: the target is approached from below, so a
    # slope larger than the prior or a lagging content cannot overshoot it); steps down are taken in full
    raise_gain: float = 0.6
    # the loop aims this far below the demonstrations' displacement (camera units), inside the success
    # tolerance, because the spill hazard rises with the displacement; 0 = the paper's rule
    target_margin: float = 0.03
    # the reach guard (feedback.py): a round that sees the content reach farther toward the front or back rim
    # than the demonstrations ever did (their highest camera reach, learned with the target) lowers the push by
    # the excess over the slope, whatever the displacement asks. Off: across portions it has not earned its place
    # (docs/design.md, "Portions and the content's reach")
    reach_guard: bool = False
    # the target moves with the portion where the demonstrations show it (feedback.PortionTarget, learned with
    # the target): the camera's coverage of the rim's interior at rest, before the first push, is the cue, read
    # at the first feedback round. Where the demonstrations show no significant dependence it is the constant
    # target either way; False: the constant target whatever they show
    portion_target: bool = True
    # [m] the commanded spatula rides this far above the follower's pose (world z; the follower's own history
    # is not lifted). 0, the default: the demonstrated height, the blade on the bowl and in the food, held
    # there by the compliant spatula arm. 0.02 is the ablation of a spatula kept out of contact
    spatula_clearance: float = 0.0
    # the commanded blade's height above the bowl is kept within the band the demonstrations command it in at the
    # same point of the cycle (learned from the dataset: leader_data.demonstrated_blade_band), the follower giving
    # its place and turn in the planned wok's frame; the follower's own history is not changed. The follower's
    # pose is 7-14 mm off the demonstrations', as much as their 6 mm press and 1 cm lift: where it dips into the
    # bowl the compliant arm presses with its full torque, where it misses the lift the bowl tilts into the
    # blade, and where it floats it never touches. False: the follower's pose as it is (closed_loop_no_band)
    blade_band: bool = True
    # the band also lowers a blade commanded above its top; False: it only raises a blade commanded under its
    # bottom, a safety filter against pressing deeper than the demonstrations do, the contact left to the
    # follower (make demo: one demonstration's band is its own press, and lowering to it at speed strikes the
    # bowl: benchmarks/force_peaks.py, the demo's section)
    blade_band_lowers: bool = True
    # the band's bounds interpolated between the centres of its bins of phase progress (leader_data.band_at), so
    # that they do not step at a bin's edge; False: constant over each bin (steps of up to 0.7 mm where the blade
    # is on the bowl, each a 12-14 N strike: benchmarks/force_peaks.py)
    blade_band_smooth: bool = True
    # WokServe-v1's closed loop: after a serve, the wok back at rest for `residue_settle` [s], the share of the
    # portion left in it is read from the top camera (the covered share of the rim's interior, times
    # `residue_per_coverage`, the camera's calibration: benchmarks/serve.py, camera_residue); above
    # `residue_goal` the leader serves again, up to `max_serves` serves in all. The goal leaves room under the
    # task's 5 % (95 % on the plate) for what the camera misses and what is still settling
    residue_goal: float = 0.02
    residue_per_coverage: float = 3.6
    residue_settle: float = 0.3
    max_serves: int = 2
    # optimisation (paper: Adam, 5-epoch linear warm-up then decay; here in optimizer steps)
    optimizer_lr: float = 3e-4
    warmup_steps: int = 100
    decay_steps: int = 3000

    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=lambda: {
        "VISUAL": NormalizationMode.IDENTITY,
        "STATE": NormalizationMode.MEAN_STD,
        "ENV": NormalizationMode.IDENTITY,
        "ACTION": NormalizationMode.MEAN_STD,
    })
    push_to_hub: bool = False

    @property
    def window_keep_steps(self) -> int:
        """Steps the follower's window keeps when it slides: `window_keep` (as an int: `--set` gives a float), else
        three quarters of the window."""
        return max(1, 3 * self.context // 4) if self.window_keep is None else int(self.window_keep)

    def __post_init__(self):
        super().__post_init__()
        if self.hidden_dim % POSE_DIM or (self.hidden_dim // POSE_DIM) == 0:
            raise ValueError(f"hidden_dim={self.hidden_dim} must be a multiple of {POSE_DIM} (one slot per pose feature)")
        if self.hidden_dim % self.n_heads:
            raise ValueError(f"hidden_dim={self.hidden_dim} must be divisible by n_heads={self.n_heads}")
        if self.token_layout not in TOKEN_LAYOUTS:
            raise ValueError(f"token_layout={self.token_layout!r}: choose one of {', '.join(TOKEN_LAYOUTS)}")
        if self.token_layout == "per_feature" and not self.use_graph:
            raise ValueError("token_layout='per_feature' keeps the features apart until the graph: it needs use_graph=True")
        if self.follower_frame not in FOLLOWER_FRAMES:
            raise ValueError(f"follower_frame={self.follower_frame!r}: choose one of {', '.join(FOLLOWER_FRAMES)}")
        if self.context < 2:
            raise ValueError("context must be >= 2 control steps")
        if self.window_keep is not None and not 1 <= self.window_keep < self.context:
            raise ValueError(f"window_keep={self.window_keep}: the follower's window keeps 1 to context - 1 = "
                             f"{self.context - 1} steps when it slides")
        if not 0.0 <= self.spatula_clearance <= 0.1:
            raise ValueError(f"spatula_clearance={self.spatula_clearance} m: use 0 (the demonstrated height) to 0.1; "
                             "below 0 the blade would be driven into the wok")

        if self.task is not None:
            from stirfry_tasks.motions import TASK_PHASES

            if self.task not in TASK_PHASES:
                raise ValueError(f"task={self.task!r}: the suite's tasks are {', '.join(TASK_PHASES)}")
        if self.max_serves < 1:
            raise ValueError(f"max_serves={self.max_serves}: a serve policy serves at least once")

    @property
    def suite_task(self) -> str:
        """The task the policy is for: `task`, or StirFry-v1 for a checkpoint saved before the field existed."""
        return self.task or DEFAULT_TASK

    @property
    def reads_leader_clock(self) -> bool:
        """`phase_input`, or the task's default when it is None."""
        return self.suite_task in PHASE_INPUT_TASKS if self.phase_input is None else self.phase_input

    @property
    def clock_dim(self) -> int:
        """Channels of the leader's clock the follower reads after the wok's 6-D pose (0: none)."""
        from stirfry_tasks.motions import TASK_PHASES

        return clock_width(len(TASK_PHASES[self.suite_task])) if self.reads_leader_clock else 0

    def get_optimizer_preset(self) -> AdamConfig:
        return AdamConfig(lr=self.optimizer_lr)

    def get_scheduler_preset(self) -> CosineDecayWithWarmupSchedulerConfig:
        return CosineDecayWithWarmupSchedulerConfig(num_warmup_steps=self.warmup_steps, num_decay_steps=self.decay_steps,
                                                    peak_lr=self.optimizer_lr, decay_lr=self.optimizer_lr * 0.05)

    def validate_features(self) -> None:
        state = self.input_features.get(STATE)
        action = self.output_features.get(ACTION)
        if state is None or state.type is not FeatureType.STATE or tuple(state.shape) != (POSES,):
            raise ValueError(f"structured_transformer needs `{STATE}` of shape ({POSES},): the two tool poses "
                             f"[wok | spatula] (x, y, z, roll, pitch, yaw); got {state}")
        if action is None or tuple(action.shape) != (POSES,):
            raise ValueError(f"structured_transformer needs a {POSES}-D `{ACTION}` [wok | spatula] tool poses; got {action}")

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        # a window of commanded poses starting one step back: [a_{t-1}, a_t, ..., a_{t+context-1}]
        return list(range(-1, self.context))

    @property
    def reward_delta_indices(self) -> None:
        return None
