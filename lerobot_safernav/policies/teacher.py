"""Distillation from a trained navigation policy, the *teacher* (``--policy.teacher_path``): its predicted
waypoints are extra labels for every (context, goal) pair of a training batch, dense where the
expert's are sparse (the expert labels only positive goals within the action range).

The teacher is held outside the student's modules (:class:`Teacher` is no ``nn.Module``), so its
weights are not in the student's state dict, optimizer or ``.to()``, and the student's ``train()``
leaves it in eval mode.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import Tensor

from lerobot_safernav.policies.configuration_navigation import load_policy_config
from lerobot_safernav.policies.modeling_navigation import pair_latent
from lerobot_safernav.policies.policy_common import TrainingInputs

# What a teacher must share with the student to label its pairs: the context it reads (frames, their
# spacing in time, their size) and the waypoints it predicts (how many, in which units).
MATCHED_SETTINGS = (
    "context_size",
    "image_height",
    "image_width",
    "fps",
    "metric_waypoint_spacing",
    "len_traj_pred",
)


def check_teacher_config(teacher_config, student_config, source: str) -> None:
    """Refuse, in one line naming both values, a teacher that cannot label the student's pairs: one
    that reads masks, or whose :data:`MATCHED_SETTINGS` differ from the student's."""
    if teacher_config.uses_masks:
        raise ValueError(
            f"--policy.teacher_path={source} is a '{teacher_config.type}' policy, which reads traversability "
            "masks; a teacher labels (context, goal) pairs alone (e.g. gnm, vint)"
        )
    for name in MATCHED_SETTINGS:
        teacher, student = getattr(teacher_config, name), getattr(student_config, name)
        if abs(float(teacher) - float(student)) > 1e-6:
            raise ValueError(
                f"--policy.teacher_path={source} has {name}={teacher} but the student has {name}={student}; "
                "a teacher must read the student's (context, goal) pairs and predict its waypoints"
            )


class Teacher:
    """A trained policy, frozen and in eval mode, that labels a training batch's pairs with its waypoints."""

    def __init__(self, policy) -> None:
        self.policy = policy.eval().requires_grad_(False)

    @classmethod
    def load(cls, source: str, student_config) -> Teacher:
        """The policy saved at ``source`` (any registered type, by LeRobot's ``from_pretrained`` of its
        type), checked against ``student_config`` (:func:`check_teacher_config`), on the student's device."""
        from lerobot.policies.factory import get_policy_class

        config = load_policy_config(source)
        check_teacher_config(config, student_config, source)
        config.device = student_config.device
        # the student has set torch's threads; the teacher's constructor would set them again from its own config
        config.cpu_threads = torch.get_num_threads()
        return cls(get_policy_class(config.type).from_pretrained(source, config=config))

    @torch.no_grad()
    def waypoints(self, inputs: TrainingInputs) -> Tensor:
        """(N, H, 4) the teacher's waypoints, in network units, for every pair of ``inputs``: its
        inference network on each pair's context and goal, each window frame encoded once."""
        model = self.policy.inference_model()
        device = inputs.frames.device
        if next(model.parameters()).device != device:  # the student was moved after the teacher loaded
            self.policy.to(device)
        return model.heads(pair_latent(model, inputs)).action


def recorded_source(source: str) -> str:
    """``source`` as the student's config records it: a local folder as its absolute path (so a resumed
    run finds it from any working directory), a Hub repo id as given."""
    path = Path(source)
    return str(path.resolve()) if path.is_dir() else source
