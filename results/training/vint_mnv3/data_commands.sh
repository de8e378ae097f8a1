# Data of the run (safernav-sim from this repository; 15.0 min for the 600 runs beside other jobs).
set -e
export HF_HUB_OFFLINE=1
B=.venv/bin
# training: 600 distinct random obstacle-free corridors x 1 phase (46,783 frames, 0.2 m and 1 s apart)
$B/safernav-sim generate --root work/free600 --repo-id local/free600 --episodes 600 --no-obstacles --seed 1000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25
# held out: 24 unseen random corridors (1,799 frames), and 20 expert runs in the obstacle-free TE / CY (1,821 frames)
$B/safernav-sim generate --root work/heldout --repo-id local/heldout --episodes 24 --no-obstacles --seed 5000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25
$B/safernav-sim generate --root work/tecy --repo-id local/tecy --episodes 20 --no-obstacles --seed 7000 --frame-stride 4 --phases 1 --height 64 --width 85 --layouts te,cy
# training (stopped after the step-1000 checkpoint for the session's time: 85.0 min, 256,000 pairs)
$B/lerobot-train --config_path=results/training/vint_mnv3/train_config.yaml --dataset.root=work/free600 --output_dir=work/vint_mnv3
# the curve (open loop at every checkpoint, G1 at the last)
$B/python scripts/learning_curve.py work/vint_mnv3 --heldout work/heldout --tecy work/tecy --windows 160 --g1-trials 5 --g1-last-only --out results/training/vint_mnv3
