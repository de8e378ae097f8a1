"""The deployment loop without ROS: camera frame in, (v, w) out.

``Navigator.step(rgb, timestamp)`` does what ViNT's navigate.py + pd_controller.py do, with the
fixes and additions SAFER-Nav needs (paper §4.7):

1. **Context at the training interval.** The policy runs (a *decision*) on a frame at least one
   decision period after the previous decision, judged by timestamps on a fixed time grid (as the
   training data were resampled); the decision rate is the context rate (1/fps: 0.25 s at 4 Hz)
   unless ``decision_rate_hz`` is a multiple r of it, and the 6-frame context is the decision's
   frame and the decision frames r, 2r, ... before it, so context frames stay 1/fps apart whatever
   the decision rate. Frames in between are not segmented or encoded; ``step`` returns the command
   of the current waypoint for them. (ViNT's navigate.py appends every camera message, so its
   context spacing is the camera's, not training's.) The first frame fills the whole context, as
   LeRobot's observation queues do.
2. **Segmentation.** For SAFER-Nav, each context frame needs a traversability mask: the one passed
   to ``step`` (``mask=``), else the segmenter's (OneFormer / SegFormer / mask folder, see
   ``lerobot_safernav.segmentation.base``) run on the 4:3-cropped full-resolution frame, as in dataset
   conversion. Late or missing masks (``mask=None`` without a segmenter, a segmenter returning
   ``None`` or raising ``SegmentationError``): the last mask is held for at most
   ``max_mask_age_frames`` context frames (its tokens are reused, not recomputed); beyond that, or
   before any mask arrived, the robot stops (``stopped_reason="segmentation_missing"``) until a
   mask arrives. Context frames keep the mask they were pushed with. An asynchronous segmenter
   (e.g. OneFormer on a GPU in another thread) passes ``mask=None`` while its result is late, or
   the newest result with ``mask_age=`` the number of context frames it is behind, which counts
   against the same limit. ViNT policies need no masks.
3. **The policy's inference path.** Frames and goal images are made into stored frames and run
   through the policy's processor step (``deploy.preprocess``), as training frames were; the context
   is the policy's ``ContextHistory`` and the blending hysteresis the policy's ``InferenceState``
   (one per navigator), and the network's outputs are its ``NavigationOutput``.
4. **Incremental encoding** (``encoder_cache``): the network runs as a backend of that path, one new
   frame encoded per context step and the goal fusion for all candidate nodes as one batch.
5. **Blending** with the policy's own ``blend`` (gamma with hysteresis, §4.6), once per step,
   then metric waypoints, topomap localization (``navigation.localize_and_choose``) and ViNT's PD
   controller with the velocity limits.
6. **Stops.** Goal reached (latched until ``reset``), no waypoint for ``waypoint_timeout_s``
   (``command_at(now)`` checks it without a frame, e.g. from a control timer), segmentation
   missing, non-finite policy outputs (``policy_nan``: a broken checkpoint must not move the robot).
   A stop command is (0, 0).
7. **Keeping up** (``deploy.realtime``): each ``step`` is timed (``Command.compute_s``); with
   ``camera_fps`` the frames missing between timestamps are counted (``Command.dropped_frames``) and
   logged; a step over ``max_step_s`` is counted (``late_steps``) and, with ``overrun="stop"``,
   stops the robot (``fell_behind``) instead of acting on ever older frames.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np
import torch
from torch import Tensor

from lerobot_safernav.deploy import navigation
from lerobot_safernav.deploy.commands import (
    GOAL_REACHED,
    NO_WAYPOINT_YET,
    POLICY_NAN,
    SEGMENTATION_MISSING,
    WAYPOINT_TIMEOUT,
    Command,
    DecisionRequest,
    FrameRequest,
    NavigatorConfig,
)
from lerobot_safernav.deploy.encoder_cache import EncodedFrame, GoalImageCache, IncrementalEncoder
from lerobot_safernav.deploy.preprocess import FramePreprocessor
from lerobot_safernav.deploy.realtime import FELL_BEHIND, StepTiming
from lerobot_safernav.networks.vint_backbone import metric_waypoints
from lerobot_safernav.policies.modeling_navigation import NavigationOutput
from lerobot_safernav.policies.policy_common import ContextHistory, calls_per_context_frame
from lerobot_safernav.segmentation.base import SegmentationError

logger = logging.getLogger(__name__)


def step_navigators(
    navigators: Sequence[Navigator],
    frames: Sequence[np.ndarray],
    timestamps: Sequence[float],
    masks: Sequence[np.ndarray | None] | None = None,
    mask_ages: Sequence[int] | None = None,
    subgoals: Sequence[int | None] | None = None,
) -> list[Command]:
    """``navigators[i].step(frames[i], timestamps[i], masks[i], mask_age=mask_ages[i])`` for all i, with
    one encoder batch for the new frames and one for all candidates. ``Navigator.step`` is this with
    one navigator, so batched and separate steps run the same code and differ only by the network's
    batching (float rounding). All navigators must drive the same model (e.g. one per simulated trial)."""
    if not navigators:
        return []
    encoder = navigators[0].encoder
    if any(nav.model is not navigators[0].model for nav in navigators):
        raise ValueError("step_navigators batches one policy: every navigator must drive the same model")
    masks = [None] * len(navigators) if masks is None else list(masks)
    mask_ages = [0] * len(navigators) if mask_ages is None else list(mask_ages)
    subgoals = [None] * len(navigators) if subgoals is None else list(subgoals)
    commands: list[Command | None] = [None] * len(navigators)
    requests = {}
    for i, nav in enumerate(navigators):
        result = nav.begin_step(
            frames[i], timestamps[i], masks[i], mask_age=mask_ages[i], subgoal=subgoals[i]
        )
        if isinstance(result, Command):
            commands[i] = result
        else:
            requests[i] = result
    if requests:
        order = list(requests)
        new_masks = [i for i in order if requests[i].mask is not None and requests[i].seg_tokens is None]
        obs_tokens, seg_tokens = encoder.encode_batch(
            torch.cat([requests[i].rgb for i in order]),
            torch.cat([requests[i].mask for i in new_masks]) if new_masks else None,
        )
        seg_of = dict(zip(new_masks, seg_tokens)) if new_masks else {}
        decisions = {}
        for row, i in enumerate(order):
            result = navigators[i]._accept(
                requests[i], obs_tokens[row], seg_of.get(i, requests[i].seg_tokens)
            )
            if isinstance(result, Command):
                commands[i] = result
            else:
                decisions[i] = result
        if decisions:
            outputs = encoder.candidates_batch(
                [d.context for d in decisions.values()],
                [d.goal_images for d in decisions.values()],
                [navigators[i].followed_candidate(d) for i, d in decisions.items()],
            )
            for (i, decision), out in zip(decisions.items(), outputs):
                commands[i] = navigators[i]._complete(decision, out)
    return commands


def policy_model(policy) -> torch.nn.Module:
    from lerobot_safernav.policies.modeling_navigation import NavigationModel

    # a policy may run another copy than the one it trains (nomad: the EMA weights)
    inference_model = getattr(policy, "inference_model", None)
    model = inference_model() if callable(inference_model) else getattr(policy, "model", None)
    if not isinstance(model, NavigationModel):
        raise TypeError(
            "expected a navigation policy (safernav, vint, gnm, nomad) whose model implements "
            f"NavigationModel, got {type(policy).__name__}"
        )
    return model


class Navigator:
    """Camera frames -> velocity commands for a navigation policy (``safernav``, ``vint``, ``gnm``,
    ``nomad``) over a topomap."""

    def __init__(
        self, policy, topomap: navigation.Topomap, segmenter=None, *, config: NavigatorConfig | None = None
    ):
        self.model = policy_model(policy)
        self.policy = policy.eval()
        pcfg = policy.config
        config = config or NavigatorConfig()
        driving = navigation.driving_settings(
            pcfg, config.waypoint_index, config.radius, config.close_threshold
        )
        self.config = replace(config, **driving._asdict())
        self.segmenter = segmenter
        self.encoder = IncrementalEncoder(
            self.model,
            self.config.encoder_backend,
            self.config.encoder_dtype,
            image_size=(pcfg.image_height, pcfg.image_width),
            context_len=pcfg.context_size + 1,
        )
        self.with_masks = self.encoder.with_masks
        self.context_len = pcfg.context_size + 1
        context_fps = float(self.config.context_fps or pcfg.fps)
        # the rate the policy was saved to be called at (its inference_rate_hz), else one per context frame
        decision_rate = float(self.config.decision_rate_hz or pcfg.inference_rate_hz or context_fps)
        self.decisions_per_context = calls_per_context_frame(decision_rate, context_fps)
        self.decision_period = 1.0 / decision_rate  # each decision encodes its frame
        self.dt = float(self.config.controller_dt or self.decision_period)
        self.spacing = float(pcfg.metric_waypoint_spacing)
        self.topomap = topomap
        self.goal_node = navigation.resolve_goal_node(self.config.goal_node, len(topomap))
        if not 0 <= self.config.start_node <= self.goal_node:
            raise ValueError(
                f"start node {self.config.start_node} must be within 0..goal node {self.goal_node}"
            )
        weight = next(self.model.parameters())  # inputs follow the model's device and dtype
        self.preprocess = FramePreprocessor(pcfg, device=weight.device, dtype=weight.dtype)
        with torch.no_grad():
            self.goals = GoalImageCache(self.preprocess.goal_tensors(topomap.images))
        self.reset()

    # ----- state -----
    def reset(self) -> None:
        """Forget the context, the held mask, the waypoint and the localization; reset gamma."""
        self.encoder.reset()
        # the policy's own inference state (context history of encoded frames, blending hysteresis),
        # one per navigator, so one policy can drive several navigators
        self.state = self.policy.new_inference_state(self.decisions_per_context)
        self.next_frame_id = 0
        self.next_decision_time: float | None = None
        self.last_timestamp: float | None = None
        self.held_mask: tuple[Tensor, Tensor] | None = None  # (mask (1,1,H,W), its seg tokens (G,d))
        self.held_mask_age = 0
        self.closest_node = self.config.start_node
        self.reached_goal = False
        self.last_waypoint_time: float | None = None
        self.last_command: Command | None = None
        self.steps = 0
        self.timing = StepTiming()
        self.fell_behind = False

    @property
    def history(self) -> ContextHistory:
        """The encoded frames of every decision of the last P context periods, oldest first."""
        return self.state.history

    # ----- public API -----
    def step(
        self, rgb: np.ndarray, timestamp: float, mask: np.ndarray | None = None, *, mask_age: int = 0
    ) -> Command:
        """Process one camera frame (H, W, 3) uint8 RGB taken at ``timestamp`` seconds.

        ``mask``: an (H, W) traversability mask (nonzero = traversable), at the camera frame's or
        at the 4:3-cropped frame's size; None: use the segmenter (if any). ``mask_age``: how many
        context frames older than this frame the given mask is (0: computed on this frame).

        The step is timed and missed camera frames are counted (``NavigatorConfig.camera_fps``,
        ``overrun``, ``max_step_s``; see ``deploy.realtime``); the first decision after ``reset`` is
        not held to the budget (it initializes the backends, many times a normal step).
        """
        if self.fell_behind:
            return self._stop(timestamp, FELL_BEHIND, **self._timing_fields())
        self.timing.arrive(float(timestamp), self.config.camera_fps)
        warmed_up = self.steps > 0  # the first decision after reset initializes the backends
        start = time.perf_counter()
        cmd = step_navigators([self], [rgb], [timestamp], [mask], [mask_age])[0]
        elapsed = time.perf_counter() - start
        budget = self.config.max_step_s or self.decision_period
        late = self.timing.finish(elapsed, budget if warmed_up else math.inf)
        if late and self.config.overrun == "stop":
            self.fell_behind = True
            logger.error(
                "stopping: a step took %.0f ms, over the %.0f ms budget", 1000 * elapsed, 1000 * budget
            )
            cmd = self._remember(self._stop(timestamp, FELL_BEHIND, stepped=cmd.stepped))
        return replace(cmd, compute_s=elapsed, **self._timing_fields())

    def _timing_fields(self) -> dict:
        return {"dropped_frames": self.timing.dropped_frames, "late_steps": self.timing.late_steps}

    def command_at(self, timestamp: float) -> Command:
        """The command for ``timestamp`` from the latest waypoint, without a new frame (a control
        timer calls this): (0, 0) once the goal is reached or the waypoint is older than the timeout."""
        if self.reached_goal:
            return self._stop(timestamp, GOAL_REACHED)
        last = self.last_command
        if last is None or last.stopped or self.last_waypoint_time is None:
            return self._stop(
                timestamp, last.stopped_reason if last is not None and last.stopped else NO_WAYPOINT_YET
            )
        if timestamp - self.last_waypoint_time > self.config.waypoint_timeout_s:
            return self._stop(timestamp, WAYPOINT_TIMEOUT)
        return replace(last, timestamp=float(timestamp), stepped=False)

    def begin_step(
        self,
        rgb: np.ndarray,
        timestamp: float,
        mask: np.ndarray | None = None,
        *,
        mask_age: int = 0,
        subgoal: int | None = None,
    ) -> FrameRequest | Command:
        """The first phase of :meth:`step` (used by :func:`step_navigators`): a Command when this frame
        needs no network (not due, goal reached, no mask yet), else the frame to encode.

        ``subgoal``: follow this node's waypoints instead of localizing by the policy's distances (a
        privileged localization from outside, e.g. the simulator's true position); the caller then
        owns the localization and the goal check."""
        if mask_age < 0:
            raise ValueError(f"mask_age must be >= 0, got {mask_age}")
        timestamp = float(timestamp)
        if self.last_timestamp is not None and timestamp < self.last_timestamp:
            raise ValueError(
                f"timestamp {timestamp} is before the previous frame's {self.last_timestamp}; "
                "call reset() when the clock restarts"
            )
        self.last_timestamp = timestamp
        if subgoal is not None and not 0 <= subgoal <= self.goal_node:
            raise ValueError(f"subgoal {subgoal} is outside the topomap's nodes 0..{self.goal_node}")
        request = self._begin(rgb, timestamp, mask, mask_age)
        if isinstance(request, FrameRequest):
            request.subgoal = subgoal
        return request

    # ----- internals -----
    def _due_for_decision(self, timestamp: float) -> bool:
        if self.next_decision_time is None:
            return True
        return timestamp >= self.next_decision_time - self.config.context_tolerance_s

    def _advance_decision_clock(self, timestamp: float) -> None:
        # A fixed grid keeps the mean spacing at 1/fps; after a gap of more than one period the grid
        # restarts at this frame instead of firing several steps in a row on late frames.
        if self.next_decision_time is None or timestamp >= self.next_decision_time + self.decision_period:
            self.next_decision_time = timestamp + self.decision_period
        else:
            self.next_decision_time += self.decision_period

    def _stop(self, timestamp: float, reason: str, **fields) -> Command:
        return Command(
            0.0,
            0.0,
            self.reached_goal,
            self.closest_node,
            stopped_reason=reason,
            timestamp=float(timestamp),
            **fields,
        )

    def _frame_mask(self, frame_id: int, cropped: np.ndarray, mask: np.ndarray | None) -> np.ndarray | None:
        """This frame's mask: the caller's, else the segmenter's; None when late or failed."""
        if mask is not None or self.segmenter is None:
            return mask
        try:
            masks = self.segmenter.traversable_masks([cropped], keys=[str(frame_id)])
        except SegmentationError as err:
            logger.warning("segmentation failed on frame %d: %s", frame_id, err)
            return None
        return None if not masks or masks[0] is None else masks[0]

    # The three phases of a step (``step_navigators`` runs them for many navigators, with one
    # network batch per phase): _begin (what to encode), _accept (the encoded frame joins the
    # context), _complete (the candidates' outputs become a command).
    def _begin(
        self, rgb: np.ndarray, timestamp: float, mask: np.ndarray | None, mask_age: int
    ) -> FrameRequest | Command:
        if self.reached_goal:
            return self._stop(timestamp, GOAL_REACHED)
        if not self._due_for_decision(timestamp):
            return self.command_at(timestamp)
        self._advance_decision_clock(timestamp)
        cropped = self.preprocess.crop(rgb)  # the segmenter's input
        request = FrameRequest(self.next_frame_id, self.preprocess.rgb_tensor(cropped), timestamp)
        self.next_frame_id += 1
        if not self.with_masks:
            return request
        mask_np = self._frame_mask(request.frame_id, cropped, mask)
        if mask_np is not None:
            request.mask = self.preprocess.mask_tensor(mask_np)
            request.mask_age = mask_age if mask is not None else 0
        elif self.held_mask is None:
            # Nothing to hold yet: the frame cannot enter a SAFER-Nav context.
            return self._remember(self._stop(timestamp, SEGMENTATION_MISSING, mask_age=None))
        else:
            self.held_mask_age += 1
            request.mask, request.seg_tokens = self.held_mask
            request.mask_age = self.held_mask_age
        return request

    def _accept(
        self, request: FrameRequest, obs_token: Tensor, seg_tokens: Tensor | None
    ) -> DecisionRequest | Command:
        frame = self.encoder.remember_frame(
            request.frame_id, request.rgb, obs_token, request.mask, seg_tokens, request.mask_age
        )
        if self.with_masks and request.seg_tokens is None:  # a new mask: it is the one to hold
            self.held_mask, self.held_mask_age = (request.mask, seg_tokens), request.mask_age
        self.history.push(frame)
        self.encoder.cache.retain(f.frame_id for f in self.history)
        if self.with_masks and frame.mask_age > self.config.max_mask_age_frames:
            return self._remember(
                self._stop(request.timestamp, SEGMENTATION_MISSING, mask_age=frame.mask_age)
            )
        if request.subgoal is not None:
            nodes = range(request.subgoal, request.subgoal + 1)
        else:
            nodes = navigation.candidate_window(self.closest_node, self.config.radius, self.goal_node)
        return DecisionRequest(
            request.timestamp, frame, nodes, self.context(), self.goals.window(nodes), request.subgoal
        )

    def context(self) -> list[EncodedFrame]:
        """The P+1 context frames, oldest first: the live one and those r, 2r, ... decisions before it."""
        return self.history.context()

    def _remember(self, command: Command) -> Command:
        self.last_command = command
        return command

    def _blend(self, out: NavigationOutput, context: list[EncodedFrame]) -> tuple[Tensor, float | None]:
        """(K, H, 4) actions in network units, blended by the policy with this navigator's state, and
        this step's gamma."""
        if out.seg_action is None:
            return out.action, None
        # (1, T, 1, H, W): one gamma per step, shared by the K candidates, whose actions differ only
        # through the goal
        masks = torch.stack([f.mask for f in context])[None]
        blended = self.policy.blend(out, masks, self.state)
        return blended, float(self.state.gamma_prev.reshape(-1)[0])

    def followed_candidate(self, decision: DecisionRequest) -> Callable[[Tensor], int]:
        """The rule that picks the candidate this decision follows from its (K,) distances: the
        caller's subgoal (the only candidate), else ViNT's (``navigation.chosen_candidate``)."""
        if decision.subgoal is not None:
            return lambda distances: 0
        return lambda distances: navigation.chosen_candidate(
            distances.detach().cpu().numpy(), self.config.close_threshold
        )[0]

    def _complete(self, decision: DecisionRequest, out: NavigationOutput) -> Command:
        timestamp, frame, nodes = decision.timestamp, decision.frame, decision.nodes
        blended, gamma = self._blend(out, decision.context)
        chunks = metric_waypoints(blended, self.spacing).cpu().numpy()
        distances = out.distance[:, 0].cpu().numpy()
        if not (np.isfinite(chunks).all() and np.isfinite(distances).all()):
            logger.error("the policy's outputs are not finite (NaN/inf) at t=%.2f s: stopping", timestamp)
            self.last_waypoint_time = None
            return self._remember(
                self._stop(
                    timestamp, POLICY_NAN, distances=distances, stepped=True, candidate_start=nodes.start
                )
            )
        followed = self.followed_candidate(decision)(out.distance[:, 0])
        if decision.subgoal is not None:  # the caller localizes: follow its node
            loc = navigation.Localization(
                np.array(chunks[0, self.config.waypoint_index]), self.closest_node, False
            )
        else:
            loc = navigation.localize_and_choose(
                distances,
                chunks,
                self.closest_node,
                nodes.start,
                self.goal_node,
                self.config.close_threshold,
                self.config.waypoint_index,
            )
        self.closest_node, self.reached_goal = loc.closest_node, loc.reached_goal
        self.steps += 1
        extras = dict(
            gamma=gamma,
            waypoint=loc.waypoint,
            distances=distances,
            stepped=True,
            candidate_start=nodes.start,
            chunk=chunks[followed],
            main_chunk=metric_waypoints(out.action[followed], self.spacing).cpu().numpy(),
            seg_chunk=None
            if out.seg_action is None
            else metric_waypoints(out.seg_action[followed], self.spacing).cpu().numpy(),
            samples=None
            if out.samples is None
            else metric_waypoints(out.samples[followed], self.spacing).cpu().numpy(),
            mask_age=frame.mask_age if self.with_masks else None,
        )
        if loc.reached_goal:
            self.last_waypoint_time = None
            return self._remember(self._stop(timestamp, GOAL_REACHED, **extras))
        v, w = navigation.pd_controller(
            loc.waypoint, dt=self.dt, max_v=self.config.max_v, max_w=self.config.max_w
        )
        self.last_waypoint_time = timestamp
        return self._remember(Command(v, w, False, self.closest_node, timestamp=timestamp, **extras))
