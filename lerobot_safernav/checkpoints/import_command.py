"""``safernav-import-vint``: the command line of :mod:`lerobot_safernav.checkpoints.vint_import` (parsed
and checked before torch is imported).

    safernav-import-vint SOURCE OUT [--as vint|safernav|nomad|gnm|safetensors]
"""

from __future__ import annotations

import argparse
import logging
import sys
from dataclasses import fields
from pathlib import Path

import lerobot_safernav
from lerobot_safernav.checkpoints.sources import checkpoint_file
from lerobot_safernav.cli_errors import add_debug_flag, cli_main, one_line
from lerobot_safernav.policies import BUILT_IN_POLICY_TYPES, policy_types


def _mismatch_line(err) -> str:
    """CheckpointMismatchError lists every key over many lines; the CLI's error is one line."""
    first = (err.missing or err.unexpected or [m[0] for m in err.mismatched] or ["?"])[0]
    heading = str(err).splitlines()[0]
    found = f"; {heading.rstrip('.')}" if heading.startswith("Architecture differences") else ""
    kind = f"{err.kind} " if err.kind else ""
    return (
        f"checkpoint {err.source_name} does not fit the model: {len(err.missing)} missing, {len(err.unexpected)} "
        f"unexpected, {len(err.mismatched)} mis-shaped tensors (first: {first}){found}; check that it is a "
        f"{kind}checkpoint of the configured architecture (--debug lists every key)"
    )


def _value_error_line(err: ValueError) -> str:
    """A CheckpointMismatchError as :func:`_mismatch_line`, any other ValueError as ``cli_errors`` words
    it. Its class is looked up among the loaded modules: a mismatch is raised only once they are loaded,
    and naming the class here would import torch before the command line is checked."""
    checkpoints = sys.modules.get("lerobot_safernav.checkpoints.vint_checkpoint")
    if checkpoints is not None and isinstance(err, checkpoints.CheckpointMismatchError):
        return _mismatch_line(err)
    return one_line(err)


@cli_main("safernav-import-vint", summaries={ValueError: _value_error_line})
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="safernav-import-vint",
        description="Import ViNT weights (vint.pth from a TRUSTED source, its .safetensors, or a vint "
        "checkpoint) into a LeRobot-loadable policy folder, or convert vint.pth to safetensors once; "
        "--as nomad imports NoMaD's nomad.pth (a plain state_dict) the same way.",
    )
    parser.add_argument("source", help="vint.pth, a .safetensors file, a vint policy folder or Hub repo id")
    parser.add_argument("out", type=Path, help="output folder (or .safetensors file with --as safetensors)")
    parser.add_argument("--as", dest="kind", choices=[*policy_types(), "safetensors"], default="vint")
    parser.add_argument(
        "--mha-num-attention-heads",
        type=int,
        default=4,
        help="cannot be read from the tensors (vint.yaml and nomad.yaml: 4)",
    )
    parser.add_argument(
        "--metric-waypoint-spacing", type=float, default=None, help="metres per step of your data"
    )
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    if args.kind in (*BUILT_IN_POLICY_TYPES, "safetensors"):
        # their loaders' first check (vint_import, nomad_import), made before torch loads: a source
        # that names a file or folder that does not exist
        checkpoint_file(args.source, "NoMaD" if args.kind == "nomad" else "ViNT")
    lerobot_safernav.register()
    from lerobot_safernav.checkpoints.vint_checkpoint import save_state_dict_safetensors
    from lerobot_safernav.checkpoints.vint_import import vint_state_from_source, write_policy_folder
    from lerobot_safernav.policies.registry import policy_spec

    # force: importing lerobot already installed a root handler, which made a plain basicConfig a no-op
    logging.basicConfig(level=logging.INFO, format="%(message)s", force=True)
    if args.kind == "safetensors":
        state = vint_state_from_source(args.source)
        save_state_dict_safetensors(state, args.out)
        print(f"wrote {len(state)} tensors to {args.out}")
        return
    overrides = {}
    if "mha_num_attention_heads" in {f.name for f in fields(policy_spec(args.kind).config_class)}:
        overrides["mha_num_attention_heads"] = args.mha_num_attention_heads  # GNM has no transformer
    if args.metric_waypoint_spacing is not None:
        overrides["metric_waypoint_spacing"] = args.metric_waypoint_spacing
    write_policy_folder(args.source, args.out, args.kind, **overrides)
    print(f"wrote a '{args.kind}' policy to {args.out}")


if __name__ == "__main__":
    main()
