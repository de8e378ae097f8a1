"""The policy registry (``policies/registry.py``): what it holds, and that a policy added as its
folder plus one ``register_policy`` line appears wherever the package lists policies (the
benchmark's methods and roles, ``safernav-sim benchmark``'s flags, ``safernav-import-vint --as``, the
contract test) and starts from its initial-checkpoint field, with no other edit."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from lerobot_safernav.policies.registry import (
    POLICIES,
    BenchmarkMethod,
    BenchmarkRole,
    PolicySpec,
    policy_spec,
    register_policy,
)

ROOT = Path(__file__).resolve().parents[1]

TOY_FILES = {
    "__init__.py": '''
        """A toy policy type, the way a new one is added: its folder and one registry line."""

        from lerobot_safernav.policies.registry import BenchmarkMethod, BenchmarkRole, PolicySpec, register_policy
        from toynav_plugin.configuration_toynav import ToyNavConfig

        register_policy(
            PolicySpec(
                "toynav",
                ToyNavConfig,
                "toy_checkpoint",
                roles=(BenchmarkRole("toynav", "--toynav", "toynav checkpoint: row Toy", (BenchmarkMethod("toynav", "Toy"),)),),
            )
        )
        ''',
    "configuration_toynav.py": """
        from dataclasses import dataclass, field

        from lerobot.configs import PreTrainedConfig

        from lerobot_safernav import schema
        from lerobot_safernav.policies.configuration_navigation import NavigationConfigMixin


        @PreTrainedConfig.register_subclass("toynav")
        @dataclass
        class ToyNavConfig(NavigationConfigMixin, PreTrainedConfig):
            toy_checkpoint: str | None = None
            optimizer_lr: float = 1e-3
            optimizer_weight_decay: float = 0.0
            optimizer_betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
            optimizer_grad_clip_norm: float = 10.0
            scheduler_warmup_steps: int = 0
            push_to_hub: bool = False

            def validate_features(self) -> None:
                self.validate_vint_features()
                self.input_features.pop(schema.MASK_KEY, None)
        """,
    "modeling_toynav.py": """
        import torch
        from torch import nn
        from torch.nn import functional as F

        from lerobot_safernav.policies.modeling_navigation import NavigationOutput, NavigationPolicy
        from lerobot_safernav.policies.policy_common import masked_mean
        from toynav_plugin.configuration_toynav import ToyNavConfig


        class ToyNavModel(nn.Module):
            uses_masks = False

            def __init__(self, config):
                super().__init__()
                self.horizon, dim = config.len_traj_pred, 8
                self.frame = nn.Linear(48, dim)
                self.goal = nn.Linear(96, dim)
                self.mix = nn.Linear((config.context_size + 2) * dim, dim)
                self.dist = nn.Linear(dim, 1)
                self.act = nn.Linear(dim, self.horizon * 4)

            @staticmethod
            def pool(images):
                return F.adaptive_avg_pool2d(images, 4).flatten(1)

            def encode_observations(self, frames):
                return self.frame(self.pool(frames))

            def encode_goals(self, current, goals):
                return self.goal(torch.cat([self.pool(current), self.pool(goals)], dim=1))

            def decode(self, obs_tokens, goal_tokens):
                return self.mix(torch.cat([obs_tokens.flatten(1), goal_tokens], dim=1))

            def heads(self, z, seg_tokens=None):
                action = self.act(z).reshape(-1, self.horizon, 4)
                return NavigationOutput(distance=self.dist(z), action=action, z=z)

            def forward(self, context, goal, masks=None):
                batch, frames = context.shape[:2]
                obs = self.encode_observations(context.flatten(0, 1)).reshape(batch, frames, -1)
                return self.heads(self.decode(obs, self.encode_goals(context[:, -1], goal)))


        class ToyNavPolicy(NavigationPolicy):
            config_class = ToyNavConfig
            name = "toynav"
            method_summary = "a toy navigation policy"

            def make_model(self, config):
                return ToyNavModel(config)

            def load_initial_checkpoint(self, source):
                self.started_from = source
                self.config.toy_checkpoint = None

            def loss_terms(self, out, inputs):
                goals = inputs.goals
                loss_dist = masked_mean((out.distance[:, 0] - goals.distance) ** 2, goals.valid.float())
                loss_action = ((out.action - inputs.labels) ** 2).mean()
                return {"loss": loss_dist + loss_action, "loss_dist": loss_dist, "loss_action": loss_action}
        """,
    "processor_toynav.py": """
        from lerobot_safernav.policies.processor_navigation import make_navigation_pre_post_processors


        def make_toynav_pre_post_processors(config, dataset_stats=None, dataset_meta=None):
            return make_navigation_pre_post_processors(config, dataset_stats)
        """,
}

PROBE = """
import contextlib, io, json, sys
from pathlib import Path

import toynav_plugin  # noqa: F401  (the registry line runs)

from lerobot_safernav.policies.registry import POLICIES
from lerobot_safernav.sim.evaluation import methods
from lerobot_safernav.sim import cli as sim_cli
from lerobot_safernav.checkpoints import import_command, vint_import
import test_policy_contract as contract

def help_of(main, argv):
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main(argv)
    return out.getvalue()

work = Path(sys.argv[1])
outputs = contract.contract_outputs("toynav", work / "contract")
folder = vint_import.write_policy_folder("toy-weights", work / "imported", "toynav")
from toynav_plugin.modeling_toynav import ToyNavPolicy
from lerobot_safernav.schema import policy_features
inputs, outs = policy_features()
started = ToyNavPolicy(POLICIES["toynav"].config_class(device="cpu", input_features=inputs, output_features=outs, toy_checkpoint="toy-weights"))
print(json.dumps({
    "registered": list(POLICIES),
    "method": methods.METHODS["toynav"].checkpoint,
    "style": [methods.METHODS["toynav"].color, methods.METHODS["toynav"].marker],
    "checkpoint_type": methods.CHECKPOINT_TYPES["toynav"],
    "benchmark_help": help_of(sim_cli.main, ["benchmark", "--help"]),
    "import_help": help_of(import_command.main, ["--help"]),
    "contract_types": list(contract.POLICY_TYPES),
    "contract_action_shape": list(outputs["select_action"].shape),
    "imported_config": json.loads((folder / "config.json").read_text()),
    "started_from": started.started_from,
}))
"""


def test_the_registry_lists_the_four_policy_types_with_their_initial_checkpoint_field():
    assert list(POLICIES)[:4] == ["safernav", "vint", "nomad", "gnm"]
    assert {t: s.initial_checkpoint_field for t, s in list(POLICIES.items())[:4]} == {
        "safernav": "vint_checkpoint",
        "vint": "vint_checkpoint",
        "nomad": "nomad_checkpoint",
        "gnm": "gnm_checkpoint",
    }
    for spec in POLICIES.values():
        assert spec.config_class().type == spec.type  # the class LeRobot registered under the name
    assert not hasattr(POLICIES["nomad"].config_class(), "vint_checkpoint")  # one initial-checkpoint field
    with pytest.raises(KeyError, match="not registered; known"):
        policy_spec("no_such_type")


def test_each_baseline_has_its_own_care_and_camera_depth_care_rows():
    for policy_type, label in (("vint", "ViNT"), ("nomad", "NoMaD"), ("gnm", "GNM")):
        (role,) = POLICIES[policy_type].roles
        assert [(m.key, m.label, m.care, m.camera_depth, m.segmented) for m in role.methods] == [
            (policy_type, label, False, False, False),
            (f"{policy_type}+care", f"{label} + CARE", True, False, False),
            (f"{policy_type}+care-camera", f"{label} + CARE, camera depth", True, True, False),
        ]


def test_register_policy_refuses_an_inconsistent_entry():
    vint = POLICIES["vint"]
    with pytest.raises(ValueError, match="not the config class LeRobot has registered"):
        register_policy(PolicySpec("vint", POLICIES["nomad"].config_class, "nomad_checkpoint"))
    with pytest.raises(ValueError, match="has no field 'weights'"):
        register_policy(PolicySpec("vint", vint.config_class, "weights"))
    taken = BenchmarkRole("safernav", "--again", "a taken role", (BenchmarkMethod("again", "Again"),))
    with pytest.raises(ValueError, match="benchmark role 'safernav' is taken"):
        register_policy(PolicySpec("vint", vint.config_class, "vint_checkpoint", roles=(taken,)))
    assert POLICIES["vint"] is vint


@pytest.mark.slow  # a fresh interpreter importing LeRobot, the simulator and the toy
def test_a_toy_policy_in_a_temporary_module_appears_everywhere(tmp_path):
    package = tmp_path / "toynav_plugin"
    package.mkdir()
    for name, text in TOY_FILES.items():
        (package / name).write_text(textwrap.dedent(text).lstrip())
    (tmp_path / "probe.py").write_text(PROBE)
    path = os.pathsep.join([str(tmp_path), str(ROOT), str(ROOT / "tests"), os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "PYTHONPATH": path, "HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": "1"}
    run = subprocess.run(
        [sys.executable, str(tmp_path / "probe.py"), str(tmp_path / "work")],
        capture_output=True,
        text=True,
        env=env,
        cwd=tmp_path,
        timeout=600,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    seen = json.loads(run.stdout.strip().splitlines()[-1])
    assert seen["registered"][-1] == "toynav"
    assert seen["method"] == "toynav" and seen["checkpoint_type"] == "toynav"  # a benchmark row and role
    assert seen["style"] == ["k", "o"]  # the benchmark's default style (sim/evaluation/methods.py)
    assert (
        "--toynav TOYNAV" in seen["benchmark_help"] and "toynav checkpoint: row Toy" in seen["benchmark_help"]
    )
    assert "toynav" in seen["import_help"].split("--as")[1].split("}")[0]  # safernav-import-vint --as
    assert seen["contract_types"][-1] == "toynav" and seen["contract_action_shape"] == [3, 20]
    assert seen["imported_config"]["type"] == "toynav"
    assert seen["imported_config"]["toy_checkpoint"] is None  # started from it, then cleared
    assert seen["started_from"] == "toy-weights"  # the base read the registry's field
