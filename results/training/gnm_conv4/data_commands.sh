# Data of the run: the vint_turns run's training set (turns400, 400 random obstacle-free corridors with
# 0..4 turns, 30,508 frames 0.2 m and 1 s apart) and its held-out sets; see ../vint_turns/data_commands.sh.
set -e
export HF_HUB_OFFLINE=1
B=.venv/bin
# training: scheduled for 20,000 steps so the cosine stays near its peak, stopped at the 90-minute budget
$B/lerobot-train --config_path=results/training/gnm_conv4/train_config.yaml
# the curve (open loop at every checkpoint)
$B/python scripts/learning_curve.py work/gnm_conv4 --heldout work/heldout --tecy work/tecy --windows 160 --out results/training/gnm_conv4
# G1 at each checkpoint (RoboMaster, obstacle-free TE + CY, privileged localization, 5 trials each), as
# learning_curve.py --g1-trials 5 runs it, one checkpoint per call:
#   from learning_curve import g1_goal_rate; g1_goal_rate(Path("work/gnm_conv4/checkpoints/001750/pretrained_model"), 5, Path(...))
